"""The NMPC of one vehicle: paper Algorithm 1 around the OCP of ``agents.control.ocp``.

Owns what every solver path shares (the step record ``ControlStep``, the check that an input may
be applied, the ``Controller`` interface the agent uses) and the paper-faithful ``baseline``
path, ``NmpcController``: the solver instance (built once, reused every step), the warm start by
shifting the previous solution, the caps on each solve, the fallback to the shifted previous
plan when a solve fails, and the solve statistics. ``agents.control.factory`` builds the path a
mission names.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from agents.control.ocp import OcpParameters, TranscribedOcp, input_bound, transcribe
from agents.control.outcome import StepOutcome
from agents.vehicle.model import N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec

SUCCESS_STATUSES = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
"""IPOPT's return statuses of a converged solve."""


def usable_input(tau: np.ndarray, spec: ControllerSpec) -> bool:
    """A solver's first input may be applied: finite and within the input bounds (to rounding).
    Anything else is a failed step, whatever status the solver gave."""
    return bool(np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= usable_input_limit(spec)))


def usable_input_limit(spec: ControllerSpec) -> np.ndarray:
    """``usable_input``'s bound on |τ|: the input bounds with room for rounding, shape (6,)."""
    return input_bound(spec) * (1 + 1e-6) + 1e-9


@dataclass
class ControlStep:
    """What one controller step decided."""

    tau: np.ndarray
    """Commanded generalized force τ*(k) [N, N·m; body], shape (6,)."""
    planned_states: np.ndarray
    """ξ*(k..k+N) of the plan used, shape (N+1, 12)."""
    planned_inputs: np.ndarray
    """τ*(k..k+N−1) [N, N·m; body], shape (N, 6)."""
    clf_slack: float
    """s_v(0) of the plan used."""
    cbf_slack_min: float
    """min over active slots of s_h(slot, 0); 1.0 with no active slot."""
    status: str
    """The time series' ``status`` text: ``StepOutcome.status`` of the outcome and the solver's
    own text (``outcome`` and ``solver_status`` split it again)."""
    solve_ms: float
    """Wall time of the whole step (parameter packing, solve, extraction) [ms]."""
    iterations: int
    """The solver's iterations in this step (IPOPT's, or the QPs' interior-point ones)."""
    fallback: bool
    """The input is not from a new plan (``StepOutcome.fallback``)."""

    @property
    def outcome(self) -> StepOutcome:
        """How the step ended (read from ``status``)."""
        return StepOutcome.of(self.status)

    @property
    def solver_status(self) -> str:
        """The solver's own return text; empty where no solver ran."""
        return StepOutcome.parse(self.status)[1]


class PlanLayout(Protocol):
    """Where a solver path keeps the plan in its decision vector."""

    def states(self, w: np.ndarray) -> np.ndarray: ...
    def inputs(self, w: np.ndarray) -> np.ndarray: ...
    def clf_slacks(self, w: np.ndarray) -> np.ndarray: ...
    def cbf_slacks(self, w: np.ndarray) -> np.ndarray: ...


def control_step(
    layout: PlanLayout,
    w: np.ndarray,
    parameters: OcpParameters,
    outcome: StepOutcome,
    solver_status: str,
    iterations: int,
) -> ControlStep:
    """The step's record from the plan ``w`` it uses (the new solution, or the fallback); its
    ``solve_ms`` is left for the caller to set."""
    states = layout.states(w)
    inputs = layout.inputs(w)
    active = parameters.sphere_active > 0.5
    s_h = layout.cbf_slacks(w)
    return ControlStep(
        tau=inputs[0].copy(),
        planned_states=states.copy(),
        planned_inputs=inputs.copy(),
        clf_slack=float(layout.clf_slacks(w)[0]),
        cbf_slack_min=float(s_h[active, 0].min()) if active.any() else 1.0,
        status=outcome.status(solver_status),
        solve_ms=0.0,
        iterations=iterations,
        fallback=outcome.fallback,
    )


class StepCounts:
    """What every controller counts of its steps, for the process's stats and the bench."""

    def __init__(self) -> None:
        self.solves = 0
        """Steps taken (solved or fallen back)."""
        self.failures = 0
        """Steps whose input came from the previous plan (a fallback outcome)."""
        self.solve_times_ms: list[float] = []
        """Each step's time [ms], from the controller's own clock."""

    def count(self, outcome: StepOutcome) -> None:
        """One more step, with ``outcome``."""
        self.solves += 1
        if outcome.fallback:
            self.failures += 1

    def timed(self, step: ControlStep, started: float) -> ControlStep:
        """``step`` with its time since ``started`` (``time.perf_counter``), kept."""
        step.solve_ms = (time.perf_counter() - started) * 1e3
        self.solve_times_ms.append(step.solve_ms)
        return step


class HeldPlanSteps(StepCounts):
    """The counts and the step record of a controller that holds its plan in ``self._w`` (laid
    out by ``self.layout``) and shifts it in place (``self._shift()``): the baseline and rti."""

    layout: PlanLayout
    _w: np.ndarray | None

    def _shift(self) -> None:
        raise NotImplementedError

    def _record(
        self,
        started: float,
        parameters: OcpParameters,
        outcome: StepOutcome,
        solver_status: str,
        iterations: int,
    ) -> ControlStep:
        """The step's record from the plan now held (the new solution, or the previous plan,
        shifted once per step since it was made, as the fallback); then the shift to the next
        step's."""
        self.count(outcome)
        step = control_step(self.layout, self._w, parameters, outcome, solver_status, iterations)
        self._shift()
        return self.timed(step, started)


class NmpcController(HeldPlanSteps):
    """``make_step(parameters)`` solves OCP_1/OCP_i and returns the first input (Algorithm 1);
    ``fallback_step`` takes the shifted previous plan without solving."""

    def __init__(
        self,
        model: VehicleModel,
        spec: ControllerSpec,
        dt: float,
        n_slots: int,
        cbf_slack_nonnegative: bool = True,
        wall_time_caps: bool = False,
    ) -> None:
        """``wall_time_caps``: cap each solve's wall time (real time, on a vehicle). Off, only the
        iteration cap applies, so a solve's result never depends on how loaded the machine is:
        lockstep runs and ``swarm simulate`` stay deterministic."""
        self.spec = spec
        self.wall_time_caps = wall_time_caps
        self.ocp: TranscribedOcp = transcribe(model, spec, dt, n_slots, cbf_slack_nonnegative)
        self.layout = self.ocp.layout
        self._solvers = {
            cap: self._build_solver(cap)
            for cap in (spec.solver_options.max_solve_time_s, spec.solver_options.initial_solve_time_s)
        }
        self._w: np.ndarray | None = None
        StepCounts.__init__(self)
        self.first_solve_cached = False  # the baseline always solves

    def _build_solver(self, time_cap_s: float) -> ca.Function:
        ocp = self.ocp
        nlp = {"x": ocp.w, "p": ocp.p, "f": ocp.objective, "g": ocp.constraints}
        options = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": self.spec.solver_options.max_iterations,
            "ipopt.max_wall_time": float(time_cap_s) if self.wall_time_caps else 1e6,
            "ipopt.tol": 1e-6,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 5,
        }
        return ca.nlpsol("ocp", "ipopt", nlp, options)

    def prepare(self, parameters: OcpParameters) -> None:
        """A converged solve before the mission clock starts: the first step's warm start."""
        w0 = self._cold_start(parameters)
        w, _, _, ok = self._solve(w0, parameters, self.spec.solver_options.initial_solve_time_s)
        self._w = w if ok else w0

    def _solve(
        self, w0: np.ndarray, parameters: OcpParameters, cap_s: float
    ) -> tuple[np.ndarray, str, int, bool]:
        """IPOPT from ``w0`` under the wall-time cap ``cap_s`` (real time only): the solution, its
        status and iterations, and whether its first input may be applied."""
        solver = self._solvers[cap_s]
        try:
            result = solver(
                x0=w0,
                p=parameters.flatten(),
                lbx=self.ocp.lbw,
                ubx=self.ocp.ubw,
                lbg=self.ocp.lbg,
                ubg=self.ocp.ubg,
            )
        except RuntimeError as error:  # CasADi refuses what it finds ill-posed by raising
            return w0, f"error:{str(error).splitlines()[-1][:120]}", 0, False
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(result["x"]).ravel()
        ok = (
            status in SUCCESS_STATUSES
            and bool(np.all(np.isfinite(w)))
            and usable_input(self.layout.inputs(w)[0], self.spec)
        )
        return w, status, int(stats.get("iter_count", -1)), ok

    # ---- Algorithm 1 -----------------------------------------------------------------------
    def make_step(self, parameters: OcpParameters, initial: bool = False) -> ControlStep:
        """One solve from the shifted previous plan; on failure the step takes that plan."""
        started = time.perf_counter()
        if self._w is None:
            self._w = self._cold_start(parameters)
            initial = True
        cap = (
            self.spec.solver_options.initial_solve_time_s
            if initial
            else self.spec.solver_options.max_solve_time_s
        )
        # The measured state is pinned by an equality constraint; put it into the guess too.
        w0 = self._w.copy()
        w0[:N_STATE] = parameters.state
        w, status, iterations, ok = self._solve(w0, parameters, cap)
        if ok:
            self._w = w
        outcome = StepOutcome.SOLVED if ok else StepOutcome.FALLBACK
        return self._record(started, parameters, outcome, status, iterations)

    def fallback_step(self, parameters: OcpParameters, outcome: StepOutcome) -> ControlStep:
        """The step without a solve: the shifted previous plan (with none yet, the cold start),
        counted as a failure, with ``outcome`` (a fallback one, e.g. ``INJECTED_FAILURE``)."""
        outcome.require_fallback()
        started = time.perf_counter()
        if self._w is None:
            self._w = self._cold_start(parameters)
        return self._record(started, parameters, outcome, "", 0)

    def _shift(self) -> None:
        """Shift the plan one step: Algorithm 1's Shift(ξ*, τ*), the next warm start."""
        layout = self.layout
        w = self._w
        shifted = w.copy()
        for sl, width in ((layout.x, N_STATE), (layout.u, N_INPUT)):
            block = w[sl].reshape(-1, width)
            shifted[sl] = np.vstack([block[1:], block[-1:]]).ravel()
        n = layout.dims.horizon
        for sl, rows in ((layout.s_v, 1), (layout.s_h, layout.dims.n_slots), (layout.s_c, 1)):
            block = w[sl].reshape(rows, n)
            shifted[sl] = np.hstack([block[:, 1:], block[:, -1:]]).ravel()
        self._w = shifted

    def _cold_start(self, parameters: OcpParameters) -> np.ndarray:
        """First iterate: the vehicle at rest at its measured state, zero input, slacks at rest."""
        layout = self.layout
        w = np.zeros(layout.n_w)
        w[layout.x] = np.tile(parameters.state, layout.dims.horizon + 1)
        w[layout.s_v] = 0.0
        w[layout.s_h] = 1.0
        return w


class Controller(Protocol):
    """What the agent needs of a solver path (``baseline`` here, ``rti`` in ``agents.control.rti``,
    ``acados`` in ``agents.control.acados_rti``)."""

    solves: int
    failures: int
    solve_times_ms: list[float]
    first_solve_cached: bool
    """Whether ``prepare`` took its converged solve from the solver cache."""

    def prepare(self, parameters: OcpParameters) -> None: ...

    def make_step(self, parameters: OcpParameters, initial: bool = False) -> ControlStep: ...

    def fallback_step(self, parameters: OcpParameters, outcome: StepOutcome) -> ControlStep:
        """The step without a solve: the shifted previous plan, counted as a failure."""
        ...
