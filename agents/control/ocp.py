"""OCP_1 and OCP_i (paper eqs. ocp1 and ocp2) from one builder.

The leader's problem is the follower's without the communication-range term: a parameter
switches that term off, so one NLP serves every agent. The problem is written stage by stage
(``StageFunctions``) and assembled into a multiple-shooting NLP; a faster solver path can reuse
the same stage functions.

Decision variables S = [ξ(0..N), τ(0..N−1), s_v(0..N−1), s_h(slot, 0..N−1), s_c(1..N)].
Parameters P (``OcpParameters``): the measured state, the tracking target along the horizon
(ξ_r for AUV1, ξ_L + A_i for a follower), the current estimate, the leader's predicted positions
and d_c, and one sphere per CBF slot (predicted centres along the horizon, r_rb + r_ob, active).

    min Σ_m  ℓ(ξ_m, τ_m) + W1·s_v,m² + W2·Σ_j (s_h,j,m − 1)² + W_c·Σ_m s_c,m
    s.t. ξ_0 = ξ_fb,  ξ_{m+1} = F(ξ_m, τ_m, v_c),  ξ ∈ X,  τ ∈ U
         (1 − α)·V(ξ_m) + s_v,m − V(ξ_{m+1}) ≥ 0,               s_v ≥ 0      (CLF)
         B_j(ξ_{m+1}) − s_h,j,m·(1 − γ)·B_j(ξ_m) ≥ 0,          s_h ≥ 0      (CBF, relaxed decay)
         ‖p_{m+1} − p_L,m+1‖² ≤ (d_c − margin)² + s_c,m,        s_c ≥ 0      (range, followers)

The range constraint is written with an exact (linear) penalty on its slack, so that it holds
whenever it can be met and the problem stays solvable when a leader is momentarily out of range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from agents.vehicle.model import N_CURRENT, N_INPUT, N_STATE, VehicleModel
from swarm.mission import ControllerSpec

INF = np.inf


@dataclass(frozen=True)
class OcpDimensions:
    horizon: int
    n_slots: int
    """CBF sphere slots: sensed obstacles first, then heard vehicles."""

    @property
    def n_x(self) -> int:
        return N_STATE * (self.horizon + 1)

    @property
    def n_u(self) -> int:
        return N_INPUT * self.horizon


@dataclass
class OcpParameters:
    """Numeric parameter values of one solve. Every array says its frame and units."""

    state: np.ndarray
    """ξ_fb, measured state [m, rad; NED | m/s, rad/s; body], shape (12,)."""
    target: np.ndarray
    """Tracking target ξ_r(k+m) or ξ_L + A_i, m = 0..N, shape (N+1, 12), same units as ``state``."""
    current_ned: np.ndarray
    """Estimated water velocity [m/s; NED], shape (3,)."""
    leader_positions: np.ndarray
    """Leader's predicted positions p_L(k+m), m = 0..N [m; NED], shape (N+1, 3)."""
    range_active: float
    """1 for a follower with a leader to stay near, 0 otherwise."""
    range_m: float
    """d_c [m]."""
    sphere_centres: np.ndarray
    """Predicted centres of each CBF sphere, m = 0..N [m; NED], shape (n_slots, N+1, 3)."""
    sphere_radii: np.ndarray
    """r_rb + r_ob of each slot [m], shape (n_slots,)."""
    sphere_active: np.ndarray
    """1 where a slot holds a sphere, 0 for an empty slot, shape (n_slots,)."""

    def flatten(self) -> np.ndarray:
        return np.concatenate(
            [
                self.state.ravel(),
                self.target.ravel(),
                self.current_ned.ravel(),
                self.leader_positions.ravel(),
                [self.range_active, self.range_m],
                self.sphere_centres.ravel(),
                self.sphere_radii.ravel(),
                self.sphere_active.ravel(),
            ]
        )


def parameter_size(dims: OcpDimensions) -> int:
    n1 = dims.horizon + 1
    return N_STATE + N_STATE * n1 + N_CURRENT + 3 * n1 + 2 + dims.n_slots * (3 * n1 + 2)


@dataclass(frozen=True)
class StageFunctions:
    """Per-stage pieces of the OCP, each a CasADi function of one stage's quantities.

    Weights are inputs, not constants, so that a compiled copy of a stage (``agents.control.stage``)
    serves every weight setting."""

    dynamics: ca.Function
    """F(ξ, τ, v_c) → ξ⁺ (RK4, paper eq. rk4)."""
    stage_cost: ca.Function
    """ℓ(ξ, τ, target, v_c, w_ξ, w_u) = eᵀ diag(w_ξ) e + (τ − τ_eq)ᵀ diag(w_u) (τ − τ_eq),
    τ_eq = τ_eq(target, v_c)."""
    clf: ca.Function
    """V(ξ, target, w_v) = eᵀ diag(w_v) e."""
    cbf: ca.Function
    """B(p, centre, r) = ‖p − centre‖² − r²  (paper eq. 8)."""


def build_stage_functions(model: VehicleModel, spec: ControllerSpec, dt: float) -> StageFunctions:
    xi = ca.SX.sym("xi", N_STATE)
    tau = ca.SX.sym("tau", N_INPUT)
    target = ca.SX.sym("target", N_STATE)
    current = ca.SX.sym("current", N_CURRENT)
    w_state = ca.SX.sym("w_state", N_STATE)
    w_input = ca.SX.sym("w_input", N_INPUT)
    w_clf = ca.SX.sym("w_clf", N_STATE)
    error = xi - target
    # The paper penalizes τᵀW_uτ; penalizing the departure from the thrust that holds the target
    # (drag, current, net buoyancy) instead removes the steady tracking lag that τᵀW_uτ trades
    # for thrust. ``input_cost: absolute`` gives the paper's form.
    tau_ref = (
        model.equilibrium_input(target, current) if spec.input_cost == "equilibrium" else ca.SX.zeros(N_INPUT)
    )
    cost = ca.sum1(w_state * error**2) + ca.sum1(w_input * (tau - tau_ref) ** 2)
    v = ca.sum1(w_clf * error**2)
    p = ca.SX.sym("p", 3)
    centre = ca.SX.sym("centre", 3)
    radius = ca.SX.sym("radius")
    barrier = ca.sumsqr(p - centre) - radius**2
    return StageFunctions(
        dynamics=model.discrete_step(dt, 1),
        stage_cost=ca.Function("stage_cost", [xi, tau, target, current, w_state, w_input], [cost]),
        clf=ca.Function("clf", [xi, target, w_clf], [v]),
        cbf=ca.Function("cbf", [p, centre, radius], [barrier]),
    )


@dataclass
class OcpLayout:
    """Where each quantity sits in the decision vector and the constraint vector."""

    dims: OcpDimensions
    n_w: int = 0
    x: slice = field(default_factory=lambda: slice(0))
    u: slice = field(default_factory=lambda: slice(0))
    s_v: slice = field(default_factory=lambda: slice(0))
    s_h: slice = field(default_factory=lambda: slice(0))
    s_c: slice = field(default_factory=lambda: slice(0))

    @classmethod
    def of(cls, dims: OcpDimensions) -> OcpLayout:
        n = dims.horizon
        sizes = [dims.n_x, dims.n_u, n, dims.n_slots * n, n]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        slices = [slice(int(offsets[i]), int(offsets[i + 1])) for i in range(len(sizes))]
        return cls(dims, int(offsets[-1]), *slices)

    def states(self, w: np.ndarray) -> np.ndarray:
        """Planned states, shape (N+1, 12)."""
        return np.asarray(w[self.x]).reshape(self.dims.horizon + 1, N_STATE)

    def inputs(self, w: np.ndarray) -> np.ndarray:
        """Planned inputs [N, N·m; body], shape (N, 6)."""
        return np.asarray(w[self.u]).reshape(self.dims.horizon, N_INPUT)

    def clf_slacks(self, w: np.ndarray) -> np.ndarray:
        return np.asarray(w[self.s_v])

    def cbf_slacks(self, w: np.ndarray) -> np.ndarray:
        """Shape (n_slots, N)."""
        return np.asarray(w[self.s_h]).reshape(self.dims.n_slots, self.dims.horizon)

    def range_slacks(self, w: np.ndarray) -> np.ndarray:
        return np.asarray(w[self.s_c])


@dataclass
class TranscribedOcp:
    """The multiple-shooting NLP: symbolic pieces plus the bounds that go with them."""

    layout: OcpLayout
    stage: StageFunctions
    w: ca.SX
    p: ca.SX
    objective: ca.SX
    constraints: ca.SX
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    n_param: int


def input_bound(spec: ControllerSpec) -> np.ndarray:
    """|τ| ≤ this, per axis [N, N·m; body], shape (6,)."""
    return np.array([spec.force_limit_n] * 3 + [spec.torque_limit_nm] * 3)


def state_bounds(spec: ControllerSpec, attitude_and_rates: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """ξ ∈ X as lower and upper bounds, shape (12,) each (±inf where unbounded): roll and pitch,
    linear speeds, angular rates. ``attitude_and_rates=False`` leaves out the roll, pitch and rate
    bounds (the fast path writes those as soft constraints)."""
    x_lb, x_ub = np.full(N_STATE, -INF), np.full(N_STATE, INF)
    x_lb[6:9], x_ub[6:9] = -spec.linear_speed_limit_m_s, spec.linear_speed_limit_m_s
    if attitude_and_rates:
        x_lb[3:5], x_ub[3:5] = -spec.attitude_limit_rad, spec.attitude_limit_rad
        x_lb[9:12], x_ub[9:12] = -spec.angular_speed_limit_rad_s, spec.angular_speed_limit_rad_s
    return x_lb, x_ub


def transcribe(
    model: VehicleModel,
    spec: ControllerSpec,
    dt: float,
    n_slots: int,
    cbf_slack_nonnegative: bool = True,
) -> TranscribedOcp:
    """Build the NLP of OCP_1/OCP_i. ``cbf_slack_nonnegative=False`` drops s_h ≥ 0: only for
    demonstrating that without it the CBF no longer guarantees safety."""
    n = spec.horizon
    dims = OcpDimensions(n, n_slots)
    layout = OcpLayout.of(dims)
    stage = build_stage_functions(model, spec, dt)
    w = ca.SX.sym("w", layout.n_w)
    p = ca.SX.sym("p", parameter_size(dims))

    # Unpack parameters in the order of OcpParameters.flatten().
    offset = 0

    def take(size: int) -> ca.SX:
        nonlocal offset
        piece = p[offset : offset + size]
        offset += size
        return piece

    x_fb = take(N_STATE)
    target = ca.reshape(take(N_STATE * (n + 1)), N_STATE, n + 1)
    current = take(N_CURRENT)
    leader_pos = ca.reshape(take(3 * (n + 1)), 3, n + 1)
    range_active, range_m = take(1), take(1)
    centres = ca.reshape(take(n_slots * 3 * (n + 1)), 3 * (n + 1), n_slots) if n_slots else None
    radii = take(n_slots)
    active = take(n_slots)
    assert offset == p.shape[0]

    xs = ca.reshape(w[layout.x], N_STATE, n + 1)
    us = ca.reshape(w[layout.u], N_INPUT, n)
    s_v = w[layout.s_v]
    s_h = ca.reshape(w[layout.s_h], n, n_slots) if n_slots else None
    s_c = w[layout.s_c]
    wts = spec.weights
    w_state, w_input, w_clf = ca.DM(wts.state), ca.DM(wts.input), ca.DM(wts.clf)
    alpha, gamma = spec.clf_decay, spec.cbf_decay

    objective = 0
    g_eq, g_clf, g_cbf, g_range = [xs[:, 0] - x_fb], [], [], []
    for m in range(n):
        x_m, x_next, u_m = xs[:, m], xs[:, m + 1], us[:, m]
        objective += (
            stage.stage_cost(x_m, u_m, target[:, m], current, w_state, w_input) + wts.clf_slack * s_v[m] ** 2
        )
        g_eq.append(x_next - stage.dynamics(x_m, u_m, current))
        g_clf.append(
            (1 - alpha) * stage.clf(x_m, target[:, m], w_clf)
            + s_v[m]
            - stage.clf(x_next, target[:, m + 1], w_clf)
        )
        for j in range(n_slots):
            c_m = centres[3 * m : 3 * m + 3, j]
            c_next = centres[3 * (m + 1) : 3 * (m + 2), j]
            b_m = stage.cbf(x_m[:3], c_m, radii[j])
            b_next = stage.cbf(x_next[:3], c_next, radii[j])
            g_cbf.append(active[j] * (b_next - s_h[m, j] * (1 - gamma) * b_m))
            objective += wts.cbf_slack * (s_h[m, j] - 1) ** 2
        kept_range = range_m - spec.range_margin_m
        g_range.append(range_active * (ca.sumsqr(x_next[:3] - leader_pos[:, m + 1]) - kept_range**2 - s_c[m]))
        objective += wts.range_slack * s_c[m]

    constraints = ca.vertcat(*g_eq, *g_clf, *g_cbf, *g_range)
    n_eq = N_STATE * (n + 1)
    lbg = np.concatenate([np.zeros(n_eq), np.zeros(n), np.zeros(len(g_cbf)), np.full(n, -INF)])
    ubg = np.concatenate([np.zeros(n_eq), np.full(n, INF), np.full(len(g_cbf), INF), np.zeros(n)])

    x_lb, x_ub = state_bounds(spec)
    u_bound = input_bound(spec)
    lbw = np.concatenate(
        [
            np.tile(x_lb, n + 1),
            np.tile(-u_bound, n),
            np.zeros(n),
            np.zeros(n * n_slots) if cbf_slack_nonnegative else np.full(n * n_slots, -INF),
            np.zeros(n),
        ]
    )
    ubw = np.concatenate([np.tile(x_ub, n + 1), np.tile(u_bound, n), np.full(n + n * n_slots + n, INF)])
    # The first state is pinned by an equality; leave its bounds open so that a measured state
    # slightly outside X (a gust, a saturation) never makes the problem infeasible.
    lbw[:N_STATE], ubw[:N_STATE] = -INF, INF
    return TranscribedOcp(layout, stage, w, p, objective, constraints, lbw, ubw, lbg, ubg, p.shape[0])
