"""The stage-wise OCP of one vehicle as both real-time-iteration paths use it (``rti`` with
HPIPM, ``acados_rti`` with acados): its stage problem, layout, compiled stage derivatives,
settings and bounds, and the plan bookkeeping they share (the rollout that restarts a failed
iteration, the shift of a plan by one stage, the test of whether the problem changed under it).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from agents.compiled.codegen import CompilationError, compiled, library_key, library_path
from agents.control.numerics import plan_is_plausible
from agents.control.ocp import OcpParameters, build_stage_functions, input_bound, state_bounds
from agents.control.stage import (
    build_stage_problem,
    settings_vector,
    stage_derivatives,
    stage_hessian_pattern,
    stage_parameters,
)
from agents.control.stage_layout import StageWiseLayout
from agents.vehicle.model import N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec

log = logging.getLogger(__name__)


CONSTRAINT_BOUNDS_KEPT = 256
"""Sets of constraint bounds (one per set of CBF slots and range row in use) kept for reuse."""


class StageWiseOcp:
    """OCP_1/OCP_i of one vehicle in the stage-wise form (``agents.control.stage``), for the
    controller settings ``spec``, a control step of ``dt`` [s] and ``n_slots`` CBF slots.

    ``compile_stages``: the stage derivatives are compiled to C (or found in the cache); where
    that fails, or with ``False``, CasADi's virtual machine evaluates them."""

    def __init__(
        self, model: VehicleModel, spec: ControllerSpec, dt: float, n_slots: int, compile_stages: bool = True
    ) -> None:
        self.spec = spec
        self.layout = StageWiseLayout(spec.horizon, n_slots)
        stage_functions = build_stage_functions(model, spec, dt)
        self.dynamics = stage_functions.dynamics
        """F(ξ, τ, v_c): one control step of the model (RK4)."""
        self.equilibrium_input = model.equilibrium_input
        """τ_eq(ξ, v_c): the input that holds the state's velocity against drag, current and
        net buoyancy."""
        self.problem = build_stage_problem(stage_functions, n_slots)
        derivatives = stage_derivatives(self.problem)
        self.derivatives_key = library_key(derivatives, shared_subexpressions=True)
        """The compiled library's key: the expression graph, CasADi's version, the compiler flags."""
        self.compiled = False
        """Whether ``derivatives`` runs compiled."""
        self.derivatives_library: Path | None = None
        """The compiled library of ``derivatives``, where it is compiled."""
        if compile_stages:
            try:
                derivatives, _ = compiled(derivatives, key=self.derivatives_key, shared_subexpressions=True)
                self.compiled = True
                self.derivatives_library = library_path(derivatives.name(), self.derivatives_key)
            except CompilationError as error:
                log.warning("stage functions not compiled (%s); using CasADi's virtual machine", error)
        self.derivatives = derivatives
        """``stage_derivatives`` of the problem, compiled where it could be."""
        self.settings = settings_vector(spec)
        self.lbw, self.ubw = self._variable_bounds()
        """Bounds of w, shape (n_w,): the hard boxes (linear speeds, inputs, slacks ≥ 0), ±inf
        where there is none."""
        self.speed_box = np.flatnonzero(np.isfinite(self.lbw[:N_STATE]))
        """The entries of ξ with a hard box (the linear speeds)."""
        self._constraint_bounds: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self.hessian_pattern = stage_hessian_pattern(self.problem)
        """The structural nonzeros of a stage's Hessian of the Lagrangian, (n_y, n_y) booleans."""

    def stage_parameters(self, parameters: OcpParameters) -> np.ndarray:
        """``stage_parameters`` for this OCP's slots, shape (N, n_q)."""
        return stage_parameters(parameters, self.layout.dims.n_slots)

    # ---- bounds ------------------------------------------------------------------------------
    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        spec, layout = self.spec, self.layout
        x_lb, x_ub = state_bounds(spec, attitude_and_rates=False)
        u_bound = input_bound(spec)
        n_slack = layout.dims.n_z - N_INPUT
        stage_lb = np.concatenate([x_lb, -u_bound, np.zeros(n_slack)])
        stage_ub = np.concatenate([x_ub, u_bound, np.full(n_slack, np.inf)])
        lbw = np.concatenate([np.tile(stage_lb, layout.horizon), x_lb])
        ubw = np.concatenate([np.tile(stage_ub, layout.horizon), x_ub])
        return lbw, ubw

    def constraint_bounds(self, parameters: OcpParameters) -> tuple[np.ndarray, np.ndarray]:
        """Each stage's constraint bounds, shape (n_c,) each; an empty CBF slot or an inactive
        range term (a row of zeros) is left unbounded, since a zero row held at its bound gives
        the interior point an arbitrary, huge multiplier that would then enter the next Hessian.
        The arrays are read-only and shared by the steps with the same rows in use."""
        empty = parameters.sphere_active < 0.5
        key = empty.tobytes() + bytes([parameters.range_active < 0.5])
        bounds = self._constraint_bounds.get(key)
        if bounds is None:
            lbc, ubc = self.problem.lbc.copy(), self.problem.ubc.copy()
            n_slots = self.layout.dims.n_slots
            unused = np.concatenate([[False], empty, [parameters.range_active < 0.5]])
            unused = np.concatenate([unused, np.zeros(len(lbc) - n_slots - 2, bool)])
            lbc[unused], ubc[unused] = -np.inf, np.inf
            lbc.setflags(write=False)
            ubc.setflags(write=False)
            if len(self._constraint_bounds) >= CONSTRAINT_BOUNDS_KEPT:
                self._constraint_bounds.clear()
            bounds = self._constraint_bounds[key] = (lbc, ubc)
        return bounds

    # ---- iterates ----------------------------------------------------------------------------
    def rest_iterate(self, parameters: OcpParameters) -> np.ndarray:
        """The vehicle at rest at its measured state in every stage, zero input, slacks at rest
        (s_h = 1, the others 0), shape (n_w,)."""
        layout = self.layout
        w = np.zeros(layout.n_w)
        stages = layout.stages(w)
        stages[:, :N_STATE] = parameters.state
        stages[:, layout.cbf_slack_columns] = 1.0
        w[layout.terminal] = parameters.state
        return w

    def fresh_iterate(self, parameters: OcpParameters, plan: np.ndarray) -> np.ndarray:
        """The inputs of ``plan`` (a w), within their bounds, rolled out through F from the
        measured state: a trajectory without gaps; slacks at rest (s_h = 1, the others 0)."""
        layout = self.layout
        w = np.zeros(layout.n_w)
        stages = layout.stages(w)
        bound = input_bound(self.spec)
        inputs = np.clip(layout.inputs(plan), -bound, bound)
        x = np.asarray(parameters.state, dtype=float)
        if not np.isfinite(inputs).all():
            inputs = np.zeros_like(inputs)
        for attempt in ("plan", "station"):
            x = np.asarray(parameters.state, dtype=float)
            for k in range(layout.horizon):
                stages[k, :N_STATE] = x
                stages[k, N_STATE : N_STATE + N_INPUT] = inputs[k]
                x = np.asarray(self.dynamics(x, inputs[k], parameters.current_ned)).ravel()
            w[layout.terminal] = x
            if attempt == "station" or plan_is_plausible(layout.states(w), self.spec):
                break
            # The plan's inputs drive the model where RK4 at the control step is no longer
            # faithful (fast rotation). Station keeping instead: drag brings the vehicle to rest
            # while the thrust holds it there against its net buoyancy and the current (with
            # no thrust at all it would rise and drift while the plan is refused).
            inputs = np.tile(self.station_keeping_input(parameters), (layout.horizon, 1))
        stages[:, layout.cbf_slack_columns] = 1.0
        return w

    def station_keeping_input(self, parameters: OcpParameters) -> np.ndarray:
        """τ [N, N·m; body] (6,) that holds the vehicle level and at rest where it is, against
        its net buoyancy and the estimated current, within the input bounds."""
        at_rest = np.zeros(N_STATE)
        at_rest[:3] = parameters.state[:3]
        at_rest[5] = parameters.state[5]
        tau = np.asarray(self.equilibrium_input(at_rest, parameters.current_ned)).ravel()
        bound = input_bound(self.spec)
        return np.clip(np.nan_to_num(tau, nan=0.0, posinf=0.0, neginf=0.0), -bound, bound)

    def shift_stages(self, v: np.ndarray, terminal_state: bool) -> np.ndarray:
        """``StageWiseLayout.shift_stages``: a vector in w's layout one stage on."""
        return self.layout.shift_stages(v, terminal_state)


def problem_changed(last: OcpParameters | None, parameters: OcpParameters, target_jump_m: float) -> bool:
    """The problem changed under the plan since the ``last`` step: the target's position jumped
    by more than ``target_jump_m`` [m] against the last step's, shifted by a step, or a sphere
    came on."""
    if last is None:
        return False
    moved = np.abs(parameters.target[:-1, :3] - last.target[1:, :3]).max()
    switched_on = (parameters.sphere_active > 0.5) & (last.sphere_active < 0.5)
    return bool(moved > target_jump_m or switched_on.any())
