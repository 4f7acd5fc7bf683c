"""The vehicle's estimate of the ocean current, from its own motion.

Each step the vehicle compares the position and linear velocity it measured with those its
model predicted from the previous state and the thrust it really produced, and attributes the
difference to the current: a least-squares step through ∂F/∂v_c, low-pass filtered.

- The prediction integrates at the plant's step (``substeps`` RK4 steps a control step, at most
  ``MAX_SUBSTEPS``): one RK4 step over the whole control step misses much of a fast-rotating
  vehicle's motion, and the estimator took that miss for a current.
- Only those six rows: the current moves them directly (it enters the model through the
  relative velocity), while what the model misses in the attitude and the angular rates reaches
  the current only through small cross terms, which a least squares over all twelve rows turns
  into large currents.

With one RK4 step and all twelve rows, a pitched vehicle near an obstacle once had its estimate
swing by 1.5 m/s in 3 s, and it drifted 0.16 m into the obstacle's margin
(``tests/agents/control/test_estimator.py``). The controller then uses the estimate
in its model (Fossen's relative-velocity formulation), so a steady current does not leave a
steady tracking offset.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from agents.compiled.codegen import compiled_if_possible
from agents.compiled.inplace import InPlaceCall
from agents.vehicle.model import LINEAR_VELOCITY, N_INPUT, N_STATE, POSITION, VehicleModel

MAX_CURRENT_M_S = 2.0
MAX_SUBSTEPS = 10
"""The most RK4 steps the prediction takes a control step (each one enlarges the compiled function)."""


class CurrentEstimator:
    def __init__(
        self, model: VehicleModel, dt: float, substeps: int = 1, gain: float = 0.1, enabled: bool = True
    ) -> None:
        """``dt``: the control step [s]; ``substeps``: the plant's steps within it (the prediction
        takes as many RK4 steps, up to ``MAX_SUBSTEPS``)."""
        xi = ca.SX.sym("xi", N_STATE)
        tau = ca.SX.sym("tau", N_INPUT)
        current = ca.SX.sym("current", 3)
        xi_next = model.discrete_step(dt, max(1, min(substeps, MAX_SUBSTEPS)))(xi, tau, current)
        self._predict = InPlaceCall(
            compiled_if_possible(
                ca.Function(
                    "current_estimator_predict",
                    [xi, tau, current],
                    [xi_next, ca.densify(ca.jacobian(xi_next, current))],
                    ["xi", "tau", "current"],
                    ["xi_next", "jacobian"],
                )
            )
        )
        self.gain = gain
        self.enabled = enabled
        self.estimate_ned = np.zeros(3)
        """Estimated water velocity [m/s; NED world]."""

    def update(
        self, previous_state: np.ndarray, applied_tau: np.ndarray, measured_state: np.ndarray
    ) -> np.ndarray:
        if not self.enabled:
            return self.estimate_ned
        io = self._predict.io
        io["xi"][:], io["tau"][:], io["current"][:] = previous_state, applied_tau, self.estimate_ned
        self._predict()
        residual = measured_state - io["xi_next"]
        jacobian = io["jacobian"].reshape(3, N_STATE).T  # ∂ξ_{k+1}/∂v_c (12, 3)
        rows = np.r_[POSITION, LINEAR_VELOCITY]
        correction, *_ = np.linalg.lstsq(jacobian[rows], residual[rows], rcond=None)
        if np.all(np.isfinite(correction)):
            self.estimate_ned = np.clip(
                self.estimate_ned + self.gain * correction, -MAX_CURRENT_M_S, MAX_CURRENT_M_S
            )
        return self.estimate_ned
