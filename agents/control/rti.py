"""The fast solver path: OCP_1/OCP_i solved by real-time iterations on a structured QP.

Same problem as ``agents.control.ocp`` (same stage cost, CLF with slack s_v, CBFs with decay-rate slack
s_h ≥ 0, range constraint with exact-penalty slack, bounds), written stage by stage so that every
term depends on one stage only:

    stage k = 0..N−1:  y_k = [ξ_k, z_k],  z_k = [τ_k, s_v,k, s_h,k (one per slot), s_c,k]
    gap:   F(ξ_k, τ_k) − ξ_{k+1} = 0
    CLF:   (1 − α)·V(ξ_k) + s_v,k − V(F(ξ_k, τ_k)) ≥ 0
    CBF j: B_j(F(ξ_k, τ_k)) − s_h,j,k·(1 − γ)·B_j(ξ_k) ≥ 0
    range: ‖F_p(ξ_k, τ_k) − p_L,k+1‖² − (d_c − margin)² − s_c,k ≤ 0
    X:     |φ|, |θ| ≤ φ_max + s_x,k and |p|, |q|, |r| ≤ ω_max + s_x,k on F(ξ_k, τ_k),  s_x ≥ 0

The last line is the one departure from the baseline's form: the roll, pitch and angular-rate
bounds of X are exact-penalty soft constraints (weight ``weights.state_bound_slack``) instead of
hard bounds. A QP linearized at a plan that the vehicle has left (a saturation, the safety filter,
a gust) can have no point within hard attitude-rate bounds even where the NLP has one; with the
exact penalty the optimum is the hard-bounded one whenever that is feasible (for a weight above
the bound's multiplier), and the QP always has a solution. The linear-speed bounds stay hard box
bounds: a BlueROV2 cannot reach them (its top surge speed is about 1 m/s).

With the gap closed, F(ξ_k, τ_k) is ξ_{k+1}, so this is the baseline's NLP with its constraints
moved one stage back: both have the same optimum (the tests check it).

Each controller step is one real-time iteration (Diehl et al. 2005; as in acados' SQP-RTI):
linearize at the shifted previous solution, build the QP with each stage's exact Hessian of the
Lagrangian made positive definite (eigenvalues floored), and solve it with HPIPM, through its own
OCP QP interface (``agents.control.hpipm``) or CasADi's ``conic``. Gauss-Newton Hessians are not an option
with the CLF in the problem (shared/notes/solver-measurements.md: its curvature, times a
multiplier of ~6e4 at t = 0, makes GN steps grow without bound). The stage derivatives are one
CasADi function, compiled to C once and cached (``agents.compiled.codegen``), and evaluated for all stages
in one call through a ``map``.

The first iterate comes from a converged IPOPT solve of the same stage-wise NLP, done at t = 0
before the mission clock starts.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from agents.compiled import blasfeo
from agents.compiled.codegen import CompilationError, compiled, library_key
from agents.compiled.inplace import InPlaceCall
from agents.control.controller import (
    INJECTED_FAILURE,
    SUCCESS_STATUSES,
    ControlStep,
    control_step,
    usable_input,
)
from agents.control.hpipm import HpipmUnavailable, OcpQpDimensions, OcpQpSolver
from agents.control.ocp import OcpParameters, StageFunctions, build_stage_functions, input_bound, state_bounds
from agents.control.solution_cache import StoredSolution, load_solution, solution_key, store_solution
from agents.vehicle.model import N_CURRENT, N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec

log = logging.getLogger(__name__)

QP_WORKSPACES = 16
"""HPIPM workspaces an rti controller keeps, one per set of CBF slots in use that it meets (1–4
MB each, 3–5 ms to set up): each vehicle of the paper mission meets 5 or 6; a large team with many
vehicle slots could meet hundreds."""
QP_INFINITY = 1.0e4
"""HPIPM's stand-in for an absent bound (CasADi's default 1e8 runs HPIPM into its iteration
limit; shared/notes/solver-measurements.md)."""
N_SETTINGS = 2 * N_STATE + N_INPUT + 9
SOFT_STATES = (3, 4, 9, 10, 11)
"""φ, θ, p, q, r: the state bounds written as soft constraints."""
FIRST_SOLVE = "rti_first_solve"
"""The name the converged first solves go under in the solver cache (``agents.control.solution_cache``)."""


@functools.cache
def _module_digest() -> str:
    """A hash of this module's source: the converged solve's NLP is assembled here, so any change
    to it gives the stored first solves new keys."""
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


@dataclass(frozen=True)
class StageDimensions:
    """Sizes of one stage of the stage-wise problem."""

    n_slots: int

    @property
    def n_z(self) -> int:
        """τ (6), s_v, s_h per slot, s_c, s_x."""
        return N_INPUT + 1 + self.n_slots + 2

    @property
    def n_y(self) -> int:
        """ξ and z of one stage."""
        return N_STATE + self.n_z

    @property
    def n_c(self) -> int:
        """CLF, one CBF per slot, range, two per soft state bound."""
        return 1 + self.n_slots + 1 + 2 * len(SOFT_STATES)

    @property
    def n_q(self) -> int:
        """Stage parameters: target_k, target_k+1, v_c, p_L,k+1, range on/off, d_c, centres at k
        and k+1, radii, slot on/off."""
        return 2 * N_STATE + N_CURRENT + 3 + 2 + 6 * self.n_slots + 2 * self.n_slots

    @property
    def n_in(self) -> int:
        return self.n_y + N_STATE + self.n_c + self.n_q + N_SETTINGS

    @property
    def n_out(self) -> int:
        n_y, n_c = self.n_y, self.n_c
        return N_STATE + N_STATE * n_y + 1 + n_y + n_c + n_c * n_y + n_y * n_y


def settings_vector(spec: ControllerSpec) -> np.ndarray:
    """Weights, decay rates and the range margin, as the stage function takes them."""
    w = spec.weights
    return np.concatenate(
        [
            w.state,
            w.input,
            w.clf,
            [
                w.clf_slack,
                w.cbf_slack,
                w.range_slack,
                w.state_bound_slack,
                spec.clf_decay,
                spec.cbf_decay,
                spec.range_margin_m,
                spec.attitude_limit_rad,
                spec.angular_speed_limit_rad_s,
            ],
        ]
    )


def stage_parameters(parameters: OcpParameters, n_slots: int) -> np.ndarray:
    """Per-stage parameter columns, shape (N, n_q): row k is what stage k reads."""
    target = parameters.target
    n = target.shape[0] - 1
    centres = parameters.sphere_centres.reshape(n_slots, n + 1, 3)
    return np.hstack(
        [
            target[:-1],
            target[1:],
            np.tile(parameters.current_ned, (n, 1)),
            parameters.leader_positions[1:],
            np.tile([parameters.range_active, parameters.range_m], (n, 1)),
            centres[:, :-1, :].transpose(1, 0, 2).reshape(n, 3 * n_slots),
            centres[:, 1:, :].transpose(1, 0, 2).reshape(n, 3 * n_slots),
            np.tile(parameters.sphere_radii, (n, 1)),
            np.tile(parameters.sphere_active, (n, 1)),
        ]
    )


@dataclass
class StageProblem:
    """One stage's terms as CasADi expressions of (ξ_k, z_k, q_k, settings)."""

    dims: StageDimensions
    x: ca.SX
    z: ca.SX
    q: ca.SX
    settings: ca.SX
    cost: ca.SX
    x_next: ca.SX
    constraints: ca.SX
    lbc: np.ndarray
    ubc: np.ndarray
    hessian_terms: tuple[ca.SX, ca.SX, ca.SX, ca.SX] | None = field(default=None, repr=False, compare=False)
    """``stage_hessian``'s result, once it has been derived (30 ms each time, three uses)."""


def build_stage_problem(stage: StageFunctions, n_slots: int) -> StageProblem:
    dims = StageDimensions(n_slots)
    x = ca.SX.sym("xi", N_STATE)
    z = ca.SX.sym("z", dims.n_z)
    q = ca.SX.sym("q", dims.n_q)
    settings = ca.SX.sym("settings", N_SETTINGS)
    tau, s_v = z[:N_INPUT], z[N_INPUT]
    s_h, s_c = z[N_INPUT + 1 : N_INPUT + 1 + n_slots], z[N_INPUT + 1 + n_slots]
    s_x = z[N_INPUT + 2 + n_slots]

    parts = ca.vertsplit(
        q,
        np.cumsum(
            [0, N_STATE, N_STATE, N_CURRENT, 3, 1, 1, 3 * n_slots, 3 * n_slots, n_slots, n_slots]
        ).tolist(),
    )
    target, target_next, current, leader_next, range_active, range_m = parts[:6]
    centres, centres_next, radii, active = parts[6:]
    s_parts = ca.vertsplit(settings, np.cumsum([0, N_STATE, N_INPUT, N_STATE] + [1] * 9).tolist())
    w_state, w_input, w_clf, w1, w2, w_range, w_bounds, alpha, gamma, margin = s_parts[:10]
    attitude_limit, rate_limit = s_parts[10:]

    x_next = stage.dynamics(x, tau, current)
    cost = (
        stage.stage_cost(x, tau, target, current, w_state, w_input)
        + w1 * s_v**2
        + w_range * s_c
        + w_bounds * s_x
    )
    clf = (1 - alpha) * stage.clf(x, target, w_clf) + s_v - stage.clf(x_next, target_next, w_clf)
    cbfs = []
    for j in range(n_slots):
        b_now = stage.cbf(x[:3], centres[3 * j : 3 * j + 3], radii[j])
        b_next = stage.cbf(x_next[:3], centres_next[3 * j : 3 * j + 3], radii[j])
        cbfs.append(active[j] * (b_next - s_h[j] * (1 - gamma) * b_now))
        cost += w2 * (s_h[j] - 1) ** 2
    kept_range = range_m - margin
    range_term = range_active * (ca.sumsqr(x_next[:3] - leader_next) - kept_range**2 - s_c)
    bounds = []
    for i in SOFT_STATES:
        limit = attitude_limit if i < 6 else rate_limit
        bounds += [limit + s_x - x_next[i], limit + s_x + x_next[i]]
    constraints = ca.vertcat(clf, *cbfs, range_term, *bounds)
    n_bounds = 2 * len(SOFT_STATES)
    lbc = np.concatenate([[0.0], np.zeros(n_slots), [-np.inf], np.zeros(n_bounds)])
    ubc = np.concatenate([[np.inf], np.full(n_slots, np.inf), [0.0], np.full(n_bounds, np.inf)])
    return StageProblem(dims, x, z, q, settings, cost, x_next, constraints, lbc, ubc)


def stage_derivatives(problem: StageProblem) -> ca.Function:
    """Everything the QP needs of one stage, as one flat input and one flat output.

    in  = [ξ_k, z_k, λ_k (gap multipliers), μ_k (constraint multipliers), q_k, settings]
    out = [F, vec(∂F/∂y), ℓ, ∇ℓ, c, vec(∂c/∂y), vec(∇²_yy (ℓ + λᵀF + μᵀc))], vec column-major."""
    dims = problem.dims
    y, lam, mu, hessian = stage_hessian(problem)
    outputs = ca.vertcat(
        problem.x_next,
        ca.vec(ca.densify(ca.jacobian(problem.x_next, y))),
        problem.cost,
        ca.densify(ca.gradient(problem.cost, y)),
        problem.constraints,
        ca.vec(ca.densify(ca.jacobian(problem.constraints, y))),
        ca.vec(ca.densify(hessian)),
    )
    inputs = ca.vertcat(y, lam, mu, problem.q, problem.settings)
    name = f"auv_stage_qp_s{dims.n_slots}"
    return ca.Function(name, [inputs], [outputs], ["stage_in"], ["stage_out"])


class StageWiseLayout:
    """Index maps of the stage-wise decision vector [y_0, …, y_{N−1}, ξ_N] and of the QP rows
    [gap_0, c_0, gap_1, c_1, …] (HPIPM's order), and the sparsity of the QP's matrices."""

    def __init__(self, horizon: int, n_slots: int) -> None:
        self.horizon = n = horizon
        self.dims = dims = StageDimensions(n_slots)
        n_y, n_c = dims.n_y, dims.n_c
        self.n_w = n * n_y + N_STATE
        self.n_rows = n * (N_STATE + n_c)
        self.terminal = slice(n * n_y, self.n_w)

        # Hessian: dense blocks on the diagonal (stage blocks, then ξ_N's).
        rows, cols = [], []
        for k in range(n):
            idx = k * n_y + np.arange(n_y)
            r, c = np.meshgrid(idx, idx, indexing="ij")
            rows.append(r.ravel()), cols.append(c.ravel())
        idx = n * n_y + np.arange(N_STATE)
        r, c = np.meshgrid(idx, idx, indexing="ij")
        rows.append(r.ravel()), cols.append(c.ravel())
        self.h_sparsity, self.h_order = _sparsity(
            self.n_w, self.n_w, np.concatenate(rows), np.concatenate(cols)
        )

        # Constraint matrix, per stage: ∂F/∂y (column-major, as the stage function gives it),
        # −I on ξ_{k+1}, then ∂c/∂y (column-major).
        rows, cols = [], []
        for k in range(n):
            row0, col0 = k * (N_STATE + n_c), k * n_y
            r, c = np.meshgrid(np.arange(N_STATE), np.arange(n_y), indexing="ij")
            rows.append(row0 + r.T.ravel()), cols.append(col0 + c.T.ravel())
            rows.append(row0 + np.arange(N_STATE)), cols.append((k + 1) * n_y + np.arange(N_STATE))
            r, c = np.meshgrid(np.arange(n_c), np.arange(n_y), indexing="ij")
            rows.append(row0 + N_STATE + r.T.ravel()), cols.append(col0 + c.T.ravel())
        self.a_sparsity, self.a_order = _sparsity(
            self.n_rows, self.n_w, np.concatenate(rows), np.concatenate(cols)
        )
        self.gap_rows = np.concatenate([k * (N_STATE + n_c) + np.arange(N_STATE) for k in range(n)])
        self.constraint_rows = np.concatenate(
            [k * (N_STATE + n_c) + N_STATE + np.arange(n_c) for k in range(n)]
        )

        # Slices of the stage function's flat output.
        sizes = [N_STATE, N_STATE * n_y, 1, n_y, n_c, n_c * n_y, n_y * n_y]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.out = [slice(int(offsets[i]), int(offsets[i + 1])) for i in range(len(sizes))]

    def stage_columns(self, w: ca.MX) -> tuple[ca.MX, ca.MX]:
        """Symbolic w as two (·, N) matrices: column k is y_k = [ξ_k, z_k], and ξ_{k+1}."""
        n, n_y = self.horizon, self.dims.n_y
        stages = ca.reshape(w[: n * n_y], n_y, n)
        return stages, ca.horzcat(stages[:N_STATE, 1:], w[self.terminal])

    def stages(self, w: np.ndarray) -> np.ndarray:
        """View of the stage blocks, shape (N, n_y)."""
        return w[: self.horizon * self.dims.n_y].reshape(self.horizon, self.dims.n_y)

    def states(self, w: np.ndarray) -> np.ndarray:
        """Planned states ξ_0..ξ_N, shape (N+1, 12)."""
        return np.vstack([self.stages(w)[:, :N_STATE], w[self.terminal]])

    def inputs(self, w: np.ndarray) -> np.ndarray:
        """Planned inputs [N, N·m; body], shape (N, 6)."""
        return self.stages(w)[:, N_STATE : N_STATE + N_INPUT]

    @property
    def cbf_slack_columns(self) -> slice:
        """Where s_h sits in a stage's y."""
        start = N_STATE + N_INPUT + 1
        return slice(start, start + self.dims.n_slots)

    def cbf_slacks(self, w: np.ndarray) -> np.ndarray:
        """s_h, shape (n_slots, N)."""
        return self.stages(w)[:, self.cbf_slack_columns].T

    def clf_slacks(self, w: np.ndarray) -> np.ndarray:
        return self.stages(w)[:, N_STATE + N_INPUT]

    def shift(self, v: np.ndarray, width: int) -> np.ndarray:
        """Drop the first of N blocks of ``width`` entries and repeat the last (Algorithm 1's Shift)."""
        blocks = v.reshape(-1, width)
        return np.vstack([blocks[1:], blocks[-1:]]).ravel()


def nonzero_function(function: ca.Function, outputs: Sequence[str]) -> ca.Function:
    """``function`` as an MX function of its inputs' nonzeros (inputs with none left out)."""
    symbols, arguments = [], {}
    for i, name in enumerate(function.name_in()):
        sparsity = function.sparsity_in(i)
        if sparsity.nnz() == 0:
            arguments[name] = ca.MX(sparsity)
            continue
        symbol = ca.MX.sym(name, sparsity.nnz())
        symbols.append((name, symbol))
        arguments[name] = ca.MX(sparsity, symbol)
    result = function.call(arguments)
    return ca.Function(
        f"{function.name()}_nz",
        [symbol for _, symbol in symbols],
        [result[name] for name in outputs],
        [name for name, _ in symbols],
        list(outputs),
    )


def _sparsity(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray) -> tuple[ca.Sparsity, np.ndarray]:
    """CCS sparsity of the given entries and the permutation from their order to CCS order."""
    order = np.lexsort((rows, cols))
    sparsity = ca.Sparsity.triplet(n_rows, n_cols, rows[order].tolist(), cols[order].tolist())
    assert sparsity.nnz() == len(rows), "duplicate entries in a QP block pattern"
    return sparsity, order


@dataclass
class _ReducedQp:
    """An HPIPM workspace for the stage-wise QP with some of its columns and rows left out."""

    solver: OcpQpSolver
    columns: np.ndarray
    """The z columns it keeps, as indices into a stage's y."""
    rows: np.ndarray
    """The constraint rows it keeps, as indices into a stage's c."""
    dropped: np.ndarray
    """The z columns left out, as indices into y."""
    convexify: BlockConvexifier
    """The stage Hessians' convexification with the dropped columns taken as decoupled."""
    dropped_step: np.ndarray = field(init=False)
    """Their step, shape (N, len(dropped)), written by ``RtiController._fill_direct``."""

    def __post_init__(self) -> None:
        self.dropped_step = np.zeros((self.solver.dims.horizon, len(self.dropped)))


class RtiController:
    """``make_step(parameters)``: one real-time iteration of OCP_1/OCP_i (Algorithm 1 with the
    fast path). Same interface and statistics as ``agents.control.controller.NmpcController``.

    A step is one QP (``solver_options.sqp_iterations``; ``sqp_iterations_on_change`` where the
    target jumped or a CBF sphere came on), bounded by HPIPM's iteration cap
    (``qp_max_iterations``), so ``wall_time_caps`` changes nothing here; it is taken for the
    common interface."""

    def __init__(
        self,
        model: VehicleModel,
        spec: ControllerSpec,
        dt: float,
        n_slots: int,
        wall_time_caps: bool = False,
        compile_stages: bool = True,
        qp_solver: bool = True,
    ) -> None:
        """``qp_solver=False``: no QP solver is set up (nor HPIPM loaded), for a caller that uses
        only the converged solve (``prepare``), as ``agents.control.acados_rti`` does."""
        self.spec = spec
        self.wall_time_caps = wall_time_caps
        self.layout = layout = StageWiseLayout(spec.horizon, n_slots)
        stage_functions = build_stage_functions(model, spec, dt)
        self._dynamics = stage_functions.dynamics
        self.problem = build_stage_problem(stage_functions, n_slots)
        derivatives = stage_derivatives(self.problem)
        self._derivatives_key = library_key(derivatives, shared_subexpressions=True)
        self.compiled = False
        if compile_stages:
            try:
                derivatives, _ = compiled(derivatives, key=self._derivatives_key, shared_subexpressions=True)
                self.compiled = True
            except CompilationError as error:
                log.warning("stage functions not compiled (%s); using CasADi's virtual machine", error)
        dims = layout.dims
        self._stage_derivatives = derivatives
        self._stages = InPlaceCall(derivatives.map(spec.horizon))
        self._stage_in = self._stages.io["stage_in"].reshape(spec.horizon, dims.n_in)
        self._stage_out = self._stages.io["stage_out"].reshape(spec.horizon, dims.n_out)
        self.settings = settings_vector(spec)
        self._stage_in[:, dims.n_in - N_SETTINGS :] = self.settings

        options = spec.solver_options
        self._lbw, self._ubw = self._variable_bounds()
        floor = options.hessian_floor
        self._hessian_pattern = stage_hessian_pattern(self.problem)
        self._convexify = BlockConvexifier(self._hessian_pattern, floor)
        self._speed_box = np.flatnonzero(np.isfinite(self._lbw[:N_STATE]))
        self._direct: OcpQpSolver | None = None
        self._direct_qps: OrderedDict[bytes, _ReducedQp] = OrderedDict()
        """HPIPM workspaces by the constraint rows they keep (``_reduced_qp``), the most
        recently used last, at most ``QP_WORKSPACES``."""
        self._reduced: _ReducedQp | None = None
        """The workspace of the QP being solved."""
        if qp_solver and options.qp_interface == "direct":
            try:
                self._direct = self._direct_solver(floor)
            except HpipmUnavailable as error:
                log.warning("HPIPM not callable directly (%s); using CasADi's conic", error)
        if qp_solver and self._direct is None:
            self._build_conic(floor)
        self._lam_x = np.zeros(layout.n_w)
        self._initial_solver: ca.Function | None = None
        self.first_solve_cached = False
        """Whether the converged first solve came from the solver cache
        (``agents.control.solution_cache``)."""
        self._last_parameters: OcpParameters | None = None
        self._w: np.ndarray | None = None
        self._lam: np.ndarray | None = None
        self.solves = 0
        self.failures = 0
        self.resets = 0
        """Steps whose QP failed from the shifted plan and was solved again from a fresh rollout."""
        self.solve_times_ms: list[float] = []

    def _direct_solver(self, floor: float, nu: int | None = None, ng: int | None = None) -> OcpQpSolver:
        """An HPIPM workspace for the stage-wise QP, or for one with ``nu`` of its z columns
        and ``ng`` of its rows (``_reduced_qp``)."""
        spec, dims = self.spec, self.layout.dims
        options = spec.solver_options
        nu = dims.n_z if nu is None else nu
        solver = OcpQpSolver(
            OcpQpDimensions(
                horizon=spec.horizon,
                nx=N_STATE,
                nu=nu,
                ng=dims.n_c if ng is None else ng,
                idxbx=(tuple(range(N_STATE)),) + (tuple(self._speed_box.tolist()),) * spec.horizon,
                idxbu=tuple(range(nu)),
            ),
            mode=options.qp_mode,
            iter_max=options.qp_max_iterations,
            tol_stat=options.qp_stationarity_tolerance,
            tol_eq=options.qp_feasibility_tolerance,
            tol_ineq=options.qp_feasibility_tolerance,
            tol_comp=options.qp_feasibility_tolerance,
            refinement_steps=options.qp_refinement_steps,
            initial_barrier=options.qp_initial_barrier,
        )
        solver.data["Q"][spec.horizon] = floor * np.eye(N_STATE)  # ξ_N: no cost of its own
        return solver

    def _build_conic(self, floor: float) -> None:
        """HPIPM through CasADi's ``conic`` (``qp_interface: casadi``)."""
        blasfeo.load()  # before the plugin loads HPIPM: the same BLASFEO as the direct interface
        spec, layout = self.spec, self.layout
        dims, options = layout.dims, spec.solver_options
        conic = ca.conic(
            "rti_qp",
            "hpipm",
            {"h": layout.h_sparsity, "a": layout.a_sparsity},
            {
                "N": spec.horizon,
                "nx": [N_STATE] * (spec.horizon + 1),
                "nu": [dims.n_z] * spec.horizon + [0],
                "ng": [dims.n_c] * spec.horizon + [0],
                "inf": QP_INFINITY,
                "error_on_fail": False,
                "print_problem": False,
                "hpipm": {
                    "iter_max": options.qp_max_iterations,
                    "mode": options.qp_mode,
                    "warm_start": 2 if options.qp_warm_start else 0,
                    "res_g_max": options.qp_stationarity_tolerance,
                    "res_b_max": options.qp_feasibility_tolerance,
                    "res_d_max": options.qp_feasibility_tolerance,
                    "res_m_max": options.qp_feasibility_tolerance,
                    **(
                        {}
                        if options.qp_refinement_steps is None
                        else {"itref_corr_max": options.qp_refinement_steps}
                    ),
                    **({} if options.qp_initial_barrier is None else {"mu0": options.qp_initial_barrier}),
                },
            },
        )
        # Through an MX function of the QP's nonzeros: a buffered call of the conic itself would
        # reuse the H, g and A of its first call (CasADi 3.8.2).
        self._qp_call = InPlaceCall(nonzero_function(conic, ("x", "lam_a", "lam_x")))
        self._qp_io = self._qp_call.io
        self._h_values = np.concatenate(
            [np.zeros(spec.horizon * dims.n_y**2), (floor * np.eye(N_STATE)).ravel()]
        )
        self._minus_identity = np.full((spec.horizon, N_STATE), -1.0)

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

    def _constraint_bounds(self, parameters: OcpParameters) -> tuple[np.ndarray, np.ndarray]:
        """Each stage's constraint bounds; an empty CBF slot or an inactive range term (a row of
        zeros) is left unbounded, since a zero row held at its bound gives the interior point an
        arbitrary, huge multiplier that would then enter the next Hessian."""
        lbc, ubc = self.problem.lbc.copy(), self.problem.ubc.copy()
        n_slots = self.layout.dims.n_slots
        unused = np.concatenate([[False], parameters.sphere_active < 0.5, [parameters.range_active < 0.5]])
        unused = np.concatenate([unused, np.zeros(len(lbc) - n_slots - 2, bool)])
        lbc[unused], ubc[unused] = -np.inf, np.inf
        return lbc, ubc

    # ---- Algorithm 1 -----------------------------------------------------------------------
    def make_step(
        self, parameters: OcpParameters, initial: bool = False, injected_failure: bool = False
    ) -> ControlStep:
        """``injected_failure``: the iteration is skipped and counted as failed (a
        ``solver-fail`` fault), so the step takes the fallback."""
        started = time.perf_counter()
        q = stage_parameters(parameters, self.layout.dims.n_slots)
        changed = problem_changed(self._last_parameters, parameters, self.spec.solver_options.target_jump_m)
        self._last_parameters = parameters
        if self._w is None:
            status, iterations, ok = self._converged_solve(parameters, q)
        elif injected_failure:
            status, iterations, ok = INJECTED_FAILURE, 0, False
        else:
            options = self.spec.solver_options
            n_qps = options.sqp_iterations
            if changed:
                n_qps = max(n_qps, options.sqp_iterations_on_change)
            try:
                status, iterations, ok = self._iterate(parameters, q, n_qps)
            except (RuntimeError, np.linalg.LinAlgError) as error:
                # CasADi refuses QP data it finds ill-posed (a NaN bound) by raising; the vehicle
                # must still get a command, and the next step must start from a sane plan.
                log.warning("rti step %d: %s", self.solves, str(error).splitlines()[-1][:200])
                status, iterations, ok = f"error:{type(error).__name__}", 0, False
                self._w, self._lam = self._fresh_iterate(parameters), np.zeros_like(self._lam)
                self.resets += 1
        self.solves += 1
        if not ok:
            self.failures += 1
            status = f"fallback:{status}"
        step = control_step(self.layout, self._w, parameters, status, iterations, fallback=not ok)
        self._shift()
        step.solve_ms = (time.perf_counter() - started) * 1e3
        self.solve_times_ms.append(step.solve_ms)
        return step

    def _iterate(self, parameters: OcpParameters, q: np.ndarray, n_qps: int) -> tuple[str, int, bool]:
        """``n_qps`` real-time iterations from the shifted previous solution. If a QP fails, once
        more from a fresh linearization point: the previous inputs rolled out from the measured
        state, with zero multipliers (so the Hessian is the cost's, convex); the shifted plan
        would otherwise stay the linearization point and keep failing."""
        status, iterations, ok, w, lam = self._attempt(parameters, q, self._w, self._lam, n_qps)
        if not ok:
            self._w, self._lam = self._fresh_iterate(parameters), np.zeros_like(self._lam)
            status, retry_iterations, ok, w, lam = self._attempt(parameters, q, self._w, self._lam, n_qps)
            iterations += retry_iterations
            self.resets += 1
        if ok:
            self._w, self._lam = w, lam
        return status, iterations, ok

    def _attempt(
        self, parameters: OcpParameters, q: np.ndarray, w: np.ndarray, lam: np.ndarray, n_qps: int
    ) -> tuple[str, int, bool, np.ndarray, np.ndarray]:
        status, iterations = "no_iteration", 0
        w, lam = w.copy(), lam.copy()
        w[:N_STATE] = parameters.state  # linearize at the measured ξ_0: the QP takes no step there
        for _ in range(n_qps):
            self._fill_qp(w, lam, parameters, q)
            if self.spec.solver_options.qp_warm_start:  # CasADi's interface only (validated)
                self._qp_io["lam_a0"][:] = lam
                self._qp_io["lam_x0"][:] = self._lam_x
            result, solved, status, qp_iterations = self._solve_qp()
            iterations += qp_iterations
            stepped, new_lam = w + result["x"], result["lam_a"]
            ok = (
                solved
                and np.isfinite(new_lam).all()
                and plan_is_plausible(self.layout.states(stepped), self.spec)
                and usable_input(self.layout.inputs(stepped)[0], self.spec)
            )
            if not ok:
                return status, iterations, False, w, lam
            w, lam = stepped, new_lam
            self._lam_x = result["lam_x"]
        return status, iterations, True, w, lam

    def _fresh_iterate(self, parameters: OcpParameters, plan: np.ndarray | None = None) -> np.ndarray:
        """The inputs of ``plan`` (default: the current plan), within their bounds, rolled out
        through F from the measured state: a trajectory without gaps; slacks at rest (s_h = 1,
        the others 0)."""
        layout = self.layout
        w = np.zeros(layout.n_w)
        stages = layout.stages(w)
        bound = input_bound(self.spec)
        inputs = np.clip(layout.inputs(self._w if plan is None else plan), -bound, bound)
        x = np.asarray(parameters.state, dtype=float)
        if not np.isfinite(inputs).all():
            inputs = np.zeros_like(inputs)
        for attempt in ("plan", "coast"):
            x = np.asarray(parameters.state, dtype=float)
            for k in range(layout.horizon):
                stages[k, :N_STATE] = x
                stages[k, N_STATE : N_STATE + N_INPUT] = inputs[k]
                x = np.asarray(self._dynamics(x, inputs[k], parameters.current_ned)).ravel()
            w[layout.terminal] = x
            if attempt == "coast" or plan_is_plausible(layout.states(w), self.spec):
                break
            # The plan's inputs drive the model where RK4 at the control step is no longer
            # faithful (fast rotation); with no thrust the drag brings the vehicle to rest.
            inputs = np.zeros_like(inputs)
        stages[:, layout.cbf_slack_columns] = 1.0
        return w

    def _solve_qp(self) -> tuple[dict[str, np.ndarray], bool, str, int]:
        """The QP's step, multipliers (CasADi's convention), success, status and iterations."""
        if self._direct is not None:
            return self._solve_direct()
        self._qp_call()
        stats = self._qp_call.stats()
        result = {name: self._qp_io[name].copy() for name in ("x", "lam_a", "lam_x")}
        status = str(stats.get("return_status", "unknown"))
        return result, bool(stats.get("success", False)), status, int(stats.get("iter_count", 0))

    def _reduced_qp(self, lbc: np.ndarray, ubc: np.ndarray) -> _ReducedQp:
        """The QP without what an empty CBF slot or an unused range row leaves in it.

        Such a row (``_constraint_bounds``) is zero and unbounded, and an empty slot's s_h then
        enters nothing but its own cost W2·(s_h − 1)²: decoupled from the rest, its step is its
        own minimizer. HPIPM's work grows with the cube of a stage's width, so with
        ``solver_options.qp_drop_empty_slots`` it is given only the columns and rows that remain."""
        layout = self.layout
        dims = layout.dims
        drop = self.spec.solver_options.qp_drop_empty_slots
        bounded = np.isfinite(lbc) | np.isfinite(ubc)
        key = bounded.tobytes() if drop else b""  # the rows kept decide the columns kept
        reduced = self._direct_qps.get(key)
        if reduced is not None:
            self._direct_qps.move_to_end(key)
        else:
            columns, rows = np.arange(dims.n_z), np.arange(dims.n_c)
            if drop:
                rows = np.flatnonzero(bounded)
                slots = np.arange(dims.n_slots)
                empty = slots[~np.isin(1 + slots, rows)]  # slot j's CBF is row 1 + j
                columns = np.setdiff1d(columns, layout.cbf_slack_columns.start - N_STATE + empty)
            if len(columns) == dims.n_z and len(rows) == dims.n_c and self._direct is not None:
                solver = self._direct
            else:
                solver = self._direct_solver(self.spec.solver_options.hessian_floor, len(columns), len(rows))
            dropped = N_STATE + np.setdiff1d(np.arange(dims.n_z), columns)
            # The dropped columns are decoupled at this instance: only the rest is decomposed.
            pattern = self._hessian_pattern.copy()
            pattern[dropped], pattern[:, dropped] = False, False
            pattern[dropped, dropped] = True
            convexifier = BlockConvexifier(pattern, self.spec.solver_options.hessian_floor)
            reduced = _ReducedQp(solver, N_STATE + columns, rows, dropped, convexifier)
            self._direct_qps[key] = reduced
            if len(self._direct_qps) > QP_WORKSPACES:
                self._direct_qps.popitem(last=False)
        return reduced

    def _fill_direct(
        self,
        w: np.ndarray,
        parameters: OcpParameters,
        jac_next: np.ndarray,
        grad: np.ndarray,
        c: np.ndarray,
        jac_c: np.ndarray,
        hessians: np.ndarray,
        gap: np.ndarray,
        lbc: np.ndarray,
        ubc: np.ndarray,
    ) -> None:
        """The same QP in HPIPM's own form (``agents.control.hpipm``): x_k = Δξ_k, u_k = Δz_k, with the
        columns and rows of ``_reduced_qp``."""
        layout = self.layout
        n, n_y, n_c = layout.horizon, layout.dims.n_y, layout.dims.n_c
        reduced = self._reduced
        if reduced is None:
            raise RuntimeError("_fill_direct before _reduced_qp")
        solver, columns, rows = reduced.solver, reduced.columns, reduced.rows
        data = solver.data
        jac_next = jac_next.reshape(n, n_y, N_STATE)  # column-major ∂F/∂y: [k, column, row]
        data["A"][:] = jac_next[:, :N_STATE]
        data["B"][:] = jac_next[:, columns]
        data["b"][:] = gap
        data["Q"][:n] = hessians[:, :N_STATE, :N_STATE]
        data["S"][:] = hessians[:, :N_STATE, columns]
        data["R"][:] = hessians[:, columns[:, None], columns]
        data["q"][:n] = grad[:, :N_STATE]
        data["r"][:] = grad[:, columns]
        jac_c = jac_c.reshape(n, n_y, n_c)
        data["C"][:] = jac_c[:, :N_STATE, rows]
        data["D"][:] = jac_c[:, columns[:, None], rows]
        lower, upper = (lbc - c)[:, rows], (ubc - c)[:, rows]
        finite_lower, finite_upper = np.isfinite(lower), np.isfinite(upper)
        data["lg"][:] = np.where(finite_lower, lower, 0.0)
        data["ug"][:] = np.where(finite_upper, upper, 0.0)
        data["lg_mask"][:] = finite_lower
        data["ug_mask"][:] = finite_upper
        stages = layout.stages(w)
        lower_y, upper_y = self._lbw[:n_y] - stages, self._ubw[:n_y] - stages
        upper_z = upper_y[:, columns]
        finite_upper_z = np.isfinite(upper_z)
        data["lbu"][:] = lower_y[:, columns]
        data["ubu"][:] = np.where(finite_upper_z, upper_z, 0.0)
        data["ubu_mask"][:] = finite_upper_z
        solver.lbx[0][:] = solver.ubx[0][:] = parameters.state - w[:N_STATE]
        states = layout.states(w)
        boxed = self._speed_box
        for k in range(1, n + 1):
            solver.lbx[k][:] = self._lbw[boxed] - states[k, boxed]
            solver.ubx[k][:] = self._ubw[boxed] - states[k, boxed]
        dropped = reduced.dropped
        if len(dropped):
            # A dropped column's Hessian row is its diagonal alone: a one-variable quadratic.
            curvature = hessians[:, dropped, dropped]
            minimizer = -grad[:, dropped] / curvature
            reduced.dropped_step[:] = np.clip(minimizer, lower_y[:, dropped], upper_y[:, dropped])

    def _solve_direct(self) -> tuple[dict[str, np.ndarray], bool, str, int]:
        layout, reduced = self.layout, self._reduced
        if reduced is None:
            raise RuntimeError("_solve_direct before _fill_direct")
        solver = reduced.solver
        ok = solver.solve()
        sol = solver.solution
        n = layout.horizon
        step = np.empty(layout.n_w)
        stages = layout.stages(step)
        stages[:, :N_STATE] = sol["x"][:n]
        stages[:, reduced.columns] = sol["u"]
        stages[:, reduced.dropped] = reduced.dropped_step
        step[layout.terminal] = sol["x"][n]
        lam = np.empty(layout.n_rows)
        # HPIPM's π_k is CasADi's multiplier of the gap row F(ξ_k, τ_k) − ξ_{k+1}, sign included
        # (tests/test_rti.py checks both conventions against each other).
        lam[layout.gap_rows] = sol["pi"].ravel()
        row_multipliers = np.zeros((n, layout.dims.n_c))  # a dropped row is unbounded: none
        row_multipliers[:, reduced.rows] = sol["lam_ug"] - sol["lam_lg"]
        lam[layout.constraint_rows] = row_multipliers.ravel()
        result = {"x": step, "lam_a": lam, "lam_x": np.zeros(layout.n_w)}
        return result, ok, solver.status_name, solver.iterations

    def _fill_qp(self, w: np.ndarray, lam: np.ndarray, parameters: OcpParameters, q: np.ndarray) -> None:
        """Write the QP at the iterate (w, lam) into the solver's input buffers (Δ form: the
        unknown is the step from w; its multipliers are the new multipliers)."""
        layout = self.layout
        dims = layout.dims
        n, n_y, n_c = layout.horizon, dims.n_y, dims.n_c
        stage_in = self._stage_in
        stage_in[:, :n_y] = layout.stages(w)
        stage_in[:, n_y : n_y + N_STATE] = lam[layout.gap_rows].reshape(n, N_STATE)
        stage_in[:, n_y + N_STATE : n_y + N_STATE + n_c] = lam[layout.constraint_rows].reshape(n, n_c)
        stage_in[:, n_y + N_STATE + n_c : dims.n_in - N_SETTINGS] = q
        self._stages()
        out = self._stage_out
        sl = layout.out
        x_next, jac_next, grad, c, jac_c = (out[:, sl[i]] for i in (0, 1, 3, 4, 5))
        lbc, ubc = self._constraint_bounds(parameters)
        convexify = self._convexify
        if self._direct is not None:
            self._reduced = self._reduced_qp(lbc, ubc)
            convexify = self._reduced.convexify
        hessians = convexify(out[:, sl[6]].reshape(n, n_y, n_y))

        gap = x_next - layout.states(w)[1:]
        if self._direct is not None:
            self._fill_direct(w, parameters, jac_next, grad, c, jac_c, hessians, gap, lbc, ubc)
            return
        qp = self._qp_io
        self._h_values[: hessians.size] = hessians.ravel()
        qp["h"][:] = self._h_values[layout.h_order]
        a_values = np.hstack([jac_next, self._minus_identity, jac_c]).ravel()
        qp["a"][:] = a_values[layout.a_order]
        qp["g"][: n * n_y] = grad.ravel()
        qp["lba"][layout.gap_rows] = -gap.ravel()
        qp["uba"][layout.gap_rows] = -gap.ravel()
        qp["lba"][layout.constraint_rows] = (lbc - c).ravel()
        qp["uba"][layout.constraint_rows] = (ubc - c).ravel()
        np.subtract(self._lbw, w, out=qp["lbx"])
        np.subtract(self._ubw, w, out=qp["ubx"])
        qp["lbx"][:N_STATE] = qp["ubx"][:N_STATE] = parameters.state - w[:N_STATE]

    # ---- the first iterate -------------------------------------------------------------------
    def prepare(self, parameters: OcpParameters) -> None:
        """The converged solve, before the mission clock starts: the first iteration's iterate."""
        self._converged_solve(parameters, stage_parameters(parameters, self.layout.dims.n_slots))

    def _converged_solve(self, parameters: OcpParameters, q: np.ndarray) -> tuple[str, int, bool]:
        """IPOPT to convergence on the stage-wise NLP: the iteration's first iterate, primal and
        dual, from the vehicle at rest at its measured state."""
        layout = self.layout
        w0 = np.zeros(layout.n_w)
        stages = layout.stages(w0)
        stages[:, :N_STATE] = parameters.state
        stages[:, layout.cbf_slack_columns] = 1.0
        w0[layout.terminal] = parameters.state
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[:N_STATE] = ubw[:N_STATE] = parameters.state
        lbg = np.zeros(layout.n_rows)
        ubg = np.zeros(layout.n_rows)
        lbc, ubc = self._constraint_bounds(parameters)
        lbg[layout.constraint_rows] = np.tile(lbc, layout.horizon)
        ubg[layout.constraint_rows] = np.tile(ubc, layout.horizon)
        p = np.concatenate([q.ravel(), self.settings])
        inputs = {"x0": w0, "p": p, "lbx": lbw, "ubx": ubw, "lbg": lbg, "ubg": ubg}
        reuse = self.spec.solver_options.reuse_first_solve
        key = self._first_solve_key(inputs) if reuse else ""
        stored = load_solution(FIRST_SOLVE, key, layout.n_w, layout.n_rows) if reuse else None
        self.first_solve_cached = stored is not None
        if stored is not None:
            w, lam, status, iterations = stored.w, stored.lam_g, stored.status, stored.iterations
        else:
            if self._initial_solver is None:
                self._initial_solver = self._build_initial_solver()
            result = self._initial_solver(**inputs)
            stats = self._initial_solver.stats()
            status = str(stats.get("return_status", "unknown"))
            iterations = int(stats.get("iter_count", -1))
            w = np.asarray(result["x"]).ravel()
            lam = np.asarray(result["lam_g"]).ravel()
            if reuse and status in SUCCESS_STATUSES:
                store_solution(FIRST_SOLVE, key, StoredSolution(w, lam, status, iterations))
        ok = (
            status in SUCCESS_STATUSES
            and np.all(np.isfinite(w))
            and usable_input(layout.inputs(w)[0], self.spec)
        )
        if not ok:
            # With no previous plan there is nothing better to hold than rest at the measured state.
            w, lam = w0, np.zeros(layout.n_rows)
        self._w, self._lam = w, lam
        return f"initial:{status}", iterations, ok

    def _first_solve_key(self, inputs: dict[str, np.ndarray]) -> str:
        """What the converged solve is a function of: the stage derivatives (their library key)
        and whether they run compiled, this module's code (which assembles the NLP around them),
        IPOPT's options, the horizon and slots, the first iterate, the bounds and the parameters."""
        return solution_key(
            [
                self._derivatives_key,
                "compiled" if self.compiled else "casadi",
                _module_digest(),
                repr(sorted(self._initial_solver_options().items())),
                f"{self.layout.horizon} {self.layout.dims.n_slots}",
                *(inputs[name] for name in sorted(inputs)),
            ]
        )

    def _build_initial_solver(self) -> ca.Function:
        """IPOPT on the stage-wise NLP: its objective and constraints one mapped stage function
        of MX symbols (0.1 s to build, where the expanded SX horizon took 1.1–1.5 s), its
        derivatives the compiled stage derivatives of the iteration's QP
        (``_initial_solver_derivatives``)."""
        layout, problem = self.layout, self.problem
        n, dims = layout.horizon, layout.dims
        stage = ca.Function(
            "stage_terms",
            [problem.x, problem.z, problem.q, problem.settings],
            [problem.cost, problem.x_next, problem.constraints],
        )
        w = ca.MX.sym("w", layout.n_w)
        q = ca.MX.sym("q", dims.n_q, n)
        settings = ca.MX.sym("settings", N_SETTINGS)
        stages, following = layout.stage_columns(w)
        cost, x_next, constraints = stage.map(n)(
            stages[:N_STATE, :], stages[N_STATE:, :], q, ca.repmat(settings, 1, n)
        )
        rows = ca.vec(ca.vertcat(x_next - following, constraints))  # per stage: gap, then the rest
        nlp = {"x": w, "p": ca.vertcat(ca.vec(q), settings), "f": ca.sum2(cost), "g": rows}
        options = {**self._initial_solver_derivatives(), **self._initial_solver_options()}
        return ca.nlpsol("rti_initial", "ipopt", nlp, options)

    def _initial_solver_options(self) -> dict[str, object]:
        return {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": 500,
            "ipopt.max_wall_time": float(self.spec.solver_options.initial_solve_time_s),
            "ipopt.tol": 1e-6,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 5,
        }

    def _initial_solver_derivatives(self) -> dict[str, ca.Function]:
        """IPOPT's gradient, constraint Jacobian and Hessian of the Lagrangian, from the same
        (compiled) stage derivatives as the iteration's QP: one call of the mapped stage function
        each, instead of CasADi's derivatives of the mapped graph, whose Hessian took 11 ms an
        evaluation (1.1 s of the head's 2.1 s first solve in the paper mission; 0.64 s now, at
        the same optimal cost; figures in the README's Solver speed section).

        With y_k's blocks taken from the stage function, the NLP's derivatives are block
        diagonal, plus the constant −I of each gap row in ξ_{k+1}. The stage Hessian is that of
        ℓ + λᵀF + μᵀc; IPOPT's is that of σℓ + λᵀF + μᵀc, so the cost's own Hessian (the stage
        Hessian at zero multipliers) is added (σ − 1) times."""
        layout, dims = self.layout, self.layout.dims
        n, n_y, n_c = layout.horizon, dims.n_y, dims.n_c
        sl = layout.out
        mapped = self._stage_derivatives.map(n)
        w = ca.MX.sym("x", layout.n_w)
        p = ca.MX.sym("p", n * dims.n_q + N_SETTINGS)
        sigma = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", layout.n_rows)
        stages, following = layout.stage_columns(w)
        q = ca.reshape(p[: n * dims.n_q], dims.n_q, n)
        settings = ca.repmat(p[n * dims.n_q :], 1, n)

        def stage_out(multipliers: ca.MX) -> ca.MX:
            return mapped(ca.vertcat(stages, multipliers, q, settings))

        at_rest = stage_out(ca.MX.zeros(N_STATE + n_c, n))
        # The stage function's blocks are dense; IPOPT gets them on their structural nonzeros
        # (fewer for its linear solver).
        problem = self.problem
        y = ca.vertcat(problem.x, problem.z)
        jacobian_pattern = ca.jacobian(ca.vertcat(problem.x_next, problem.constraints), y).sparsity()
        hessian_pattern = ca.triu(stage_hessian(problem)[3]).sparsity()
        # ∂(gap_k, c_k)/∂w: the stage blocks, then the −I of ξ_{k+1} in the gap rows.
        blocks = [
            ca.project(
                ca.vertcat(
                    ca.reshape(at_rest[sl[1], k], N_STATE, n_y), ca.reshape(at_rest[sl[5], k], n_c, n_y)
                ),
                jacobian_pattern,
            )
            for k in range(n)
        ]
        stage, entry = np.divmod(np.arange(n * N_STATE), N_STATE)
        following_cols = (stage + 1) * n_y + entry  # ξ_{k+1}; the last one is ξ_N, at n·n_y
        minus_identity = ca.DM(
            ca.Sparsity.triplet(layout.n_rows, layout.n_w, layout.gap_rows.tolist(), following_cols.tolist()),
            -1.0,
        )
        jac_g = ca.horzcat(ca.diagcat(*blocks), ca.MX(layout.n_rows, N_STATE)) + minus_identity
        g = ca.vec(ca.vertcat(at_rest[sl[0], :] - following, at_rest[sl[4], :]))
        grad_f = ca.vertcat(ca.vec(at_rest[sl[3], :]), ca.MX.zeros(N_STATE, 1))  # dense: IPOPT's
        f = ca.sum2(at_rest[sl[2], :])
        multiplied = stage_out(ca.reshape(lam_g, N_STATE + n_c, n))
        hessian_blocks = [
            ca.project(
                ca.reshape(multiplied[sl[6], k] + (sigma - 1) * at_rest[sl[6], k], n_y, n_y), hessian_pattern
            )
            for k in range(n)
        ]
        hessian = ca.diagcat(*hessian_blocks, ca.MX(N_STATE, N_STATE))
        return {
            "grad_f": ca.Function("rti_grad_f", [w, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("rti_jac_g", [w, p], [g, jac_g], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function(
                "rti_hess_lag",
                [w, p, sigma, lam_g],
                [hessian],
                ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x"],
            ),
        }

    # ---- plan bookkeeping --------------------------------------------------------------------
    def _shift(self) -> None:
        """Shift primal and dual iterates one stage: the next step's linearization point."""
        self._w = self._shift_stages(self._w, terminal_state=True)
        self._lam_x = self._shift_stages(self._lam_x, terminal_state=False)
        self._lam = self.layout.shift(self._lam, N_STATE + self.layout.dims.n_c)

    def _shift_stages(self, v: np.ndarray, terminal_state: bool) -> np.ndarray:
        """[y_1, …, y_{N−1}, y_{N−1}, ξ_N]; with ``terminal_state`` the repeated stage starts
        from ξ_N, the state the plan ends in."""
        layout = self.layout
        n_y = layout.dims.n_y
        stages = layout.shift(v[: layout.horizon * n_y], n_y).reshape(layout.horizon, n_y)
        terminal = v[layout.terminal]
        if terminal_state:
            stages[-1, :N_STATE] = terminal
        return np.concatenate([stages.ravel(), terminal])


def problem_changed(last: OcpParameters | None, parameters: OcpParameters, target_jump_m: float) -> bool:
    """The problem changed under the plan since the ``last`` step: the target's position jumped
    by more than ``target_jump_m`` [m] against the last step's, shifted by a step, or a sphere
    came on."""
    if last is None:
        return False
    moved = np.abs(parameters.target[:-1, :3] - last.target[1:, :3]).max()
    switched_on = (parameters.sphere_active > 0.5) & (last.sphere_active < 0.5)
    return bool(moved > target_jump_m or switched_on.any())


def compile_stage_library(
    model: VehicleModel, spec: ControllerSpec, dt: float, n_slots: int
) -> tuple[str, bool]:
    """Build (or find in the cache) the compiled stage derivatives these settings use; returns
    the function's name and whether it was compiled now. ``swarm compile`` calls it, e.g. when an
    image is built, so that a vehicle never waits for a compiler."""
    derivatives = stage_derivatives(build_stage_problem(build_stage_functions(model, spec, dt), n_slots))
    _, built = compiled(derivatives, shared_subexpressions=True)
    return derivatives.name(), built


PLAUSIBLE_ATTITUDE_RAD = 1.4
"""No plan is taken whose roll or pitch exceeds this [rad] (the Euler kinematics are singular
at π/2)."""
PLAUSIBLE_RATE_FACTOR = 2.0
"""… or whose angular rates exceed this many times their (soft) bound: beyond, the model's RK4
at the control step diverges (quadratic drag), and linearizing there gives overflowing data."""


def plan_is_plausible(states: np.ndarray, spec: ControllerSpec) -> bool:
    """A planned state sequence (N+1, 12) [NED world pose, body velocities] that is finite and
    physically possible for the vehicle: a QP step beyond this is refused as a failed step."""
    if not np.isfinite(states).all():
        return False
    attitude_limit = min(PLAUSIBLE_ATTITUDE_RAD, 1.5 * spec.attitude_limit_rad)
    rate_limit = PLAUSIBLE_RATE_FACTOR * spec.angular_speed_limit_rad_s
    attitude_ok = np.abs(states[:, 3:5]).max() <= attitude_limit
    return bool(attitude_ok and np.abs(states[:, 9:12]).max() <= rate_limit)


def stage_hessian(problem: StageProblem) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """y_k, the multipliers λ_k (gap) and μ_k (constraints), and ∇²_yy (ℓ + λᵀF + μᵀc)."""
    if problem.hessian_terms is None:
        y = ca.vertcat(problem.x, problem.z)
        lam = ca.SX.sym("lam", N_STATE)
        mu = ca.SX.sym("mu", problem.dims.n_c)
        lagrangian = problem.cost + ca.dot(lam, problem.x_next) + ca.dot(mu, problem.constraints)
        hessian, _ = ca.hessian(lagrangian, y)
        problem.hessian_terms = (y, lam, mu, hessian)
    return problem.hessian_terms


def stage_hessian_pattern(problem: StageProblem) -> np.ndarray:
    """The structural nonzeros of a stage's Hessian of the Lagrangian, (n_y, n_y) booleans."""
    return np.array(stage_hessian(problem)[3].sparsity(), dtype=bool)


class BlockConvexifier:
    """``convexify`` of the stage blocks, done on the part of each block that is coupled.

    A variable whose Hessian row has no structural off-diagonal entry (s_v: a square cost; s_c
    and the state-bound slack: linear) is its own 1×1 block; the eigenvalue floor of the whole
    block is the floor of those diagonal entries together with the eigenvalue floor of the
    coupled rest, so only that rest (24 of 27 rows here) is decomposed."""

    def __init__(self, pattern: np.ndarray, floor: float) -> None:
        off_diagonal = pattern & ~np.eye(len(pattern), dtype=bool)
        coupled = off_diagonal.any(axis=1)
        self.coupled = np.flatnonzero(coupled)
        self.separate = np.flatnonzero(~coupled)
        self.floor = floor

    def __call__(self, hessians: np.ndarray) -> np.ndarray:
        out = np.zeros_like(hessians)
        core = (slice(None), self.coupled[:, None], self.coupled)
        blocks = hessians[core]
        # A block whose eigenvalues all exceed the floor is its own floor; a Cholesky
        # factorization of it minus floor·I tells so at a tenth of a decomposition's cost
        # (about three blocks in four, on the paper mission).
        indefinite = not_definite(blocks - self.floor * np.eye(len(self.coupled)))
        if indefinite:
            blocks[indefinite] = convexify(blocks[indefinite], self.floor)
        out[core] = blocks
        diagonal = (slice(None), self.separate, self.separate)
        out[diagonal] = np.maximum(hessians[diagonal], self.floor)
        return out


def not_definite(blocks: np.ndarray) -> list[int]:
    """Indices of the symmetric blocks (M, n, n) that have no Cholesky factor."""
    if _batched_cholesky is not None:
        # numpy's batched factorization, which marks a failed block with NaN instead of
        # raising for the whole stack: one call instead of one per block.
        with np.errstate(invalid="ignore"):
            factors = _batched_cholesky(blocks, signature="d->d")
        return np.flatnonzero(np.isnan(factors).any(axis=(1, 2))).tolist()
    indefinite = []
    for k, block in enumerate(blocks):
        try:
            np.linalg.cholesky(block)
        except np.linalg.LinAlgError:
            indefinite.append(k)
    return indefinite


try:  # numpy's internal gufunc behind np.linalg.cholesky; the loop above where it is missing
    from numpy.linalg._umath_linalg import cholesky_lo as _batched_cholesky
except ImportError:  # pragma: no cover - depends on the numpy build
    _batched_cholesky = None


def convexify(hessians: np.ndarray, floor: float) -> np.ndarray:
    """Each symmetric block with its eigenvalues floored at ``floor``, shape (N, n, n)."""
    values, vectors = np.linalg.eigh(hessians)
    np.maximum(values, floor, out=values)
    return (vectors * values[:, None, :]) @ vectors.transpose(0, 2, 1)
