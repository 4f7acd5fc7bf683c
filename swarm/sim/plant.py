"""The truth simulation of one vehicle: the world the controller does not see directly.

Owns what lies between a commanded generalized force and the motion it produces:
- thruster allocation and saturation of the BlueROV2 Heavy (eight T200 thrusters);
- the ocean current (constant part plus a seeded first-order Gauss-Markov variation, NED);
- integration of ``agents.vehicle.model`` at the plant rate, finer than the control rate.
"""

from __future__ import annotations

import numpy as np

from agents.compiled.codegen import compiled_if_possible
from agents.compiled.inplace import InPlaceCall
from agents.vehicle.model import N_INPUT, N_STATE, VehicleModel
from agents.vehicle.thrusters import ThrusterAllocation


class OceanCurrent:
    """Irrotational current in NED: mean + first-order Gauss-Markov variation, seeded.

    Each NED component b follows ḃ = −b/T + w, with w white noise scaled so that b has the
    stationary standard deviation ``std_m_s`` (Fossen 2011, §8.3), discretised exactly.
    """

    def __init__(
        self,
        mean_ned: np.ndarray,
        std_m_s: float,
        time_constant_s: float,
        seed: int,
    ) -> None:
        self.mean_ned = np.asarray(mean_ned, dtype=float)
        self.std_m_s = float(std_m_s)
        self.time_constant_s = float(time_constant_s)
        self._rng = np.random.default_rng(seed)
        self._variation = self._rng.normal(0.0, self.std_m_s, 3) if self.std_m_s > 0 else np.zeros(3)

    @property
    def velocity_ned(self) -> np.ndarray:
        """Current water velocity [m/s; NED world]."""
        return self.mean_ned + self._variation

    def advance(self, dt: float) -> None:
        if self.std_m_s <= 0:
            return
        decay = np.exp(-dt / self.time_constant_s)
        innovation_std = self.std_m_s * np.sqrt(1.0 - decay**2)
        self._variation = decay * self._variation + self._rng.normal(0.0, innovation_std, 3)


class Plant:
    """One vehicle's truth state, advanced at the plant rate under current and saturation.

    ``make_step(tau)`` holds the commanded τ for one control period (zero-order hold) and
    integrates ``control_dt / plant_dt`` RK4 steps, updating the current at each one.
    """

    def __init__(
        self,
        model: VehicleModel,
        initial_state: np.ndarray,
        control_dt: float,
        plant_dt: float,
        current: OceanCurrent,
        allocation: ThrusterAllocation | None = None,
    ) -> None:
        substeps = round(control_dt / plant_dt)
        if substeps < 1 or abs(substeps * plant_dt - control_dt) > 1e-9:
            raise ValueError(
                f"control_dt ({control_dt} s) must be a whole multiple of plant_dt ({plant_dt} s)"
            )
        self._substeps = substeps
        self._plant_dt = control_dt / substeps
        # One call integrates the whole control period: x accumulates over the substeps, each
        # with its own current (CasADi's mapaccum: the same RK4 step, chained).
        self._period = InPlaceCall(
            compiled_if_possible(model.discrete_step(self._plant_dt, 1).mapaccum("plant_period", substeps))
        )
        self._period_in = [self._period.io[name] for name in self._period.function.name_in()]
        self._period_out = self._period.io[self._period.function.name_out(0)]
        self.state = np.asarray(initial_state, dtype=float).reshape(N_STATE).copy()
        self.current = current
        self.allocation = allocation or ThrusterAllocation()
        self.applied_tau = np.zeros(6)
        self.saturated = False

    @property
    def plant_dt(self) -> float:
        """The integration step [s]."""
        return self._plant_dt

    @property
    def substep_states(self) -> np.ndarray:
        """The truth state ξ after each plant step of the last ``make_step``, (substeps, 12): row i
        at t_k + (i + 1)·plant_dt, the last row ``state`` (what the integration left, read, not
        computed again)."""
        return self._period_out.reshape(self._substeps, N_STATE).copy()

    def make_step(self, tau_command: np.ndarray) -> np.ndarray:
        """Apply τ [N, N·m; body] for one control period; return the new truth state ξ."""
        tau, self.saturated = self.allocation.saturate(tau_command)
        self.applied_tau = tau
        state_in, tau_in, current_in = self._period_in  # column-major: one column a substep
        currents = current_in.reshape(self._substeps, 3)
        for i in range(self._substeps):
            currents[i] = self.current.velocity_ned
            self.current.advance(self._plant_dt)
        state_in[:] = self.state
        tau_in.reshape(self._substeps, N_INPUT)[:] = np.asarray(tau, dtype=float)
        self._period()
        self.state = self._period_out[-N_STATE:].copy()
        return self.state.copy()
