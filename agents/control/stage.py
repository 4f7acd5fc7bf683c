"""The stage formulation of the fast paths' OCP: OCP_1/OCP_i of ``agents.control.ocp`` written
stage by stage, so that every term depends on one stage only.

    stage k = 0..N−1:  y_k = [ξ_k, z_k],  z_k = [τ_k, s_v,k, s_h,k (one per slot), s_c,k, s_x,k]
    gap:   F(ξ_k, τ_k) − ξ_{k+1} = 0
    CLF:   (1 − α)·V(ξ_k) + s_v,k − V(F(ξ_k, τ_k)) ≥ 0
    CBF j: B_j(F(ξ_k, τ_k)) − s_h,j,k·(1 − γ)·B_j(ξ_k) ≥ 0
    range: ‖F_p(ξ_k, τ_k) − p_L,k+1‖² − (d_c − margin)² − s_c,k ≤ 0
    X:     |φ|, |θ| ≤ φ_max + s_x,k and |p|, |q|, |r| ≤ ω_max + s_x,k on F(ξ_k, τ_k),  s_x ≥ 0

Same problem as the baseline's (same stage cost, CLF with slack s_v, CBFs with decay-rate slack
s_h ≥ 0, range constraint with exact-penalty slack, bounds) but for the last line, the one
departure from the baseline's form: the roll, pitch and angular-rate bounds of X are
exact-penalty soft constraints (weight ``weights.state_bound_slack``) instead of hard bounds. A
QP linearized at a plan that the vehicle has left (a saturation, the safety filter, a gust) can
have no point within hard attitude-rate bounds even where the NLP has one; with the exact
penalty the optimum is the hard-bounded one whenever that is feasible (for a weight above the
bound's multiplier), and the QP always has a solution. The linear-speed bounds stay hard box
bounds: a BlueROV2 cannot reach them (its top surge speed is about 1 m/s).

With the gap closed, F(ξ_k, τ_k) is ξ_{k+1}, so this is the baseline's NLP with its constraints
moved one stage back: both have the same optimum (``tests/test_rti.py`` checks it).

Owns the stage's sizes (``StageDimensions``), its parameters (``stage_parameters``,
``settings_vector``), its terms as CasADi expressions (``build_stage_problem``) and the one
function of its derivatives that the QP and the converged first solve evaluate
(``stage_derivatives``), compiled to C once and cached (``agents.compiled.codegen``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from agents.compiled.codegen import compiled
from agents.control.ocp import OcpParameters, StageFunctions, build_stage_functions
from agents.vehicle.model import N_CURRENT, N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec

N_SETTINGS = 2 * N_STATE + N_INPUT + 9
"""Length of ``settings_vector``: W_ξ, W_u and W_v diagonals, then nine scalars."""
SOFT_STATES = (3, 4, 9, 10, 11)
"""φ, θ, p, q, r: the state bounds written as soft constraints."""


@dataclass(frozen=True)
class StageDimensions:
    """Sizes of one stage of the stage-wise problem with ``n_slots`` CBF slots."""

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
        """Length of ``stage_derivatives``' flat input: y, λ, μ, q, settings."""
        return self.n_y + N_STATE + self.n_c + self.n_q + N_SETTINGS

    @property
    def n_out(self) -> int:
        """Length of ``stage_derivatives``' flat output: F, ∂F/∂y, ℓ, ∇ℓ, c, ∂c/∂y, ∇²L."""
        n_y, n_c = self.n_y, self.n_c
        return N_STATE + N_STATE * n_y + 1 + n_y + n_c + n_c * n_y + n_y * n_y


def settings_vector(spec: ControllerSpec) -> np.ndarray:
    """Weights, decay rates, the range margin and the soft state bounds, as the stage function
    takes them, shape (``N_SETTINGS``,)."""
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
    """Per-stage parameters, shape (N, n_q): row k is what stage k reads (targets at k and k+1,
    current [m/s; NED], the leader's position at k+1 [m; NED], the range term, the spheres'
    centres at k and k+1 [m; NED], radii [m] and on/off). Every entry is a copy of one of
    ``parameters.flatten()``'s, so it is gathered from there in one indexing call
    (``_stage_parameter_index``, which ``_stage_parameter_blocks`` defines)."""
    n = parameters.target.shape[0] - 1
    flat = parameters.flatten()
    if n < 1:
        raise ValueError(f"a target of {n + 1} stage(s): a horizon of N stages has N + 1")
    index, flat_size = _stage_parameter_index(n, n_slots)
    if flat.shape != (flat_size,):
        raise ValueError(
            f"OCP parameters of {flat.size} numbers, not the {flat_size} of a horizon of {n} with "
            f"{n_slots} CBF slots"
        )
    return flat[index]


@functools.cache
def _stage_parameter_index(n: int, n_slots: int) -> tuple[np.ndarray, int]:
    """Where each entry of ``stage_parameters`` is in ``OcpParameters.flatten()``, (N, n_q), and
    ``flatten()``'s length, for horizon ``n`` and ``n_slots`` slots. Each parameter holds
    distinct labels (in the shapes ``OcpParameters`` documents), the blocks are written with the
    labels in place of values, and each label is looked up in ``flatten()``'s output: the order
    is ``flatten``'s own, written nowhere else."""
    shapes = {
        "state": (N_STATE,),
        "target": (n + 1, N_STATE),
        "current_ned": (N_CURRENT,),
        "leader_positions": (n + 1, 3),
        "range_active": (),
        "range_m": (),
        "sphere_centres": (n_slots, n + 1, 3),
        "sphere_radii": (n_slots,),
        "sphere_active": (n_slots,),
    }
    fields, start = {}, 0
    for name, shape in shapes.items():
        size = int(np.prod(shape))
        labels = np.arange(start, start + size, dtype=float)
        fields[name] = float(labels[0]) if shape == () else labels.reshape(shape)
        start += size
    located = OcpParameters(**fields)
    position = np.empty(start, dtype=np.intp)
    position[located.flatten().astype(np.intp)] = np.arange(start)  # label → place in flatten()
    index = position[_stage_parameter_blocks(located, n_slots).astype(np.intp)]
    index.setflags(write=False)
    return index, start


def _stage_parameter_blocks(parameters: OcpParameters, n_slots: int) -> np.ndarray:
    """``stage_parameters``, written block by block: its definition."""
    target = parameters.target
    n = target.shape[0] - 1
    centres = parameters.sphere_centres.reshape(n_slots, n + 1, 3)
    q = np.empty((n, StageDimensions(n_slots).n_q))
    ends = np.cumsum([N_STATE, N_STATE, N_CURRENT, 3, 2, 3 * n_slots, 3 * n_slots, n_slots, n_slots])
    q[:, : ends[0]] = target[:-1]
    q[:, ends[0] : ends[1]] = target[1:]
    q[:, ends[1] : ends[2]] = parameters.current_ned
    q[:, ends[2] : ends[3]] = parameters.leader_positions[1:]
    q[:, ends[3]] = parameters.range_active
    q[:, ends[3] + 1] = parameters.range_m
    q[:, ends[4] : ends[5]] = centres[:, :-1, :].transpose(1, 0, 2).reshape(n, 3 * n_slots)
    q[:, ends[5] : ends[6]] = centres[:, 1:, :].transpose(1, 0, 2).reshape(n, 3 * n_slots)
    q[:, ends[6] : ends[7]] = parameters.sphere_radii
    q[:, ends[7] : ends[8]] = parameters.sphere_active
    return q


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
    """``stage_hessian``'s result, derived once (it is slow to derive) for its several uses."""


def build_stage_problem(stage: StageFunctions, n_slots: int) -> StageProblem:
    """The stage's cost ℓ, dynamics F and constraints c (with their bounds) for ``n_slots`` CBF
    slots, as expressions of the symbols ξ_k (12), z_k (``n_z``), q_k (``n_q``) and the settings."""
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


def compile_stage_library(
    model: VehicleModel, spec: ControllerSpec, dt: float, n_slots: int
) -> tuple[str, bool]:
    """Build (or find in the cache) the compiled stage derivatives these settings use; returns
    the function's name and whether it was compiled now. ``swarm compile`` calls it, e.g. when an
    image is built, so that a vehicle never waits for a compiler."""
    derivatives = stage_derivatives(build_stage_problem(build_stage_functions(model, spec, dt), n_slots))
    _, built = compiled(derivatives, shared_subexpressions=True)
    return derivatives.name(), built
