"""The vehicle's estimate of the ocean current, from its own motion.

Each step the vehicle compares the state it measured with the one its model predicted from the
previous state and the thrust it really produced, and attributes the difference to the current:
a least-squares step through ∂F/∂v_c, low-pass filtered. The controller then uses the estimate
in its model (Fossen's relative-velocity formulation), so a steady current does not leave a
steady tracking offset.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from agents.compiled.codegen import compiled_if_possible
from agents.compiled.inplace import InPlaceCall
from agents.vehicle.model import ANGLE_INDICES, N_INPUT, N_STATE, VehicleModel, wrap_angle

MAX_CURRENT_M_S = 2.0


class CurrentEstimator:
    def __init__(self, model: VehicleModel, dt: float, gain: float = 0.1, enabled: bool = True) -> None:
        xi = ca.SX.sym("xi", N_STATE)
        tau = ca.SX.sym("tau", N_INPUT)
        current = ca.SX.sym("current", 3)
        xi_next = model.discrete_step(dt, 1)(xi, tau, current)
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
        residual[list(ANGLE_INDICES)] = wrap_angle(residual[list(ANGLE_INDICES)])
        jacobian = io["jacobian"].reshape(3, N_STATE).T  # ∂ξ_{k+1}/∂v_c (12, 3)
        correction, *_ = np.linalg.lstsq(jacobian, residual, rcond=None)
        if np.all(np.isfinite(correction)):
            self.estimate_ned = np.clip(
                self.estimate_ned + self.gain * correction, -MAX_CURRENT_M_S, MAX_CURRENT_M_S
            )
        return self.estimate_ned
