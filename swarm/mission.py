"""The mission file: its schema (pydantic, unknown keys rejected, versioned) and its loading.

A mission says who is in the team and in what chain, what AUV1 is to track, which formation
each follower is to hold and when, what is in the water (obstacles, current), how the
controllers are tuned, and how results are judged. Every default is written here, with its reason.

All positions are [m; NED world], velocities [m/s; NED world] unless said otherwise, angles
[rad], times [s] from mission start.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from link_emulator.settings import LinkSettings
from swarm.security import SecuritySpec
from swarm.strict import Strict

SCHEMA_VERSION = 1
RESERVED_IDS = frozenset(
    {"obstacles", "coordinator", "emulator", "link_emulator", "recorder", "world", "router"}
)
"""Names the runtime uses for its own processes and files; no vehicle may take one."""

AGENT_ID_PATTERN = r"^[a-z][a-z0-9_]{0,31}$"
"""Agent ids appear in key expressions and file names: lower-case letters, digits, underscores."""

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]
Vec12 = Annotated[list[float], Field(min_length=12, max_length=12)]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]


class AffineVector(Strict):
    """A 6-vector that is affine in mission time: value(t) = a + b·t (paper Table 1)."""

    a: Vec6
    """Constant part [m, m, m, rad, rad, rad]."""
    b: Vec6 = [0.0] * 6
    """Rate [m/s, m/s, m/s, rad/s, rad/s, rad/s]."""

    def value(self, t: float) -> np.ndarray:
        return np.asarray(self.a) + np.asarray(self.b) * t

    def rate(self) -> np.ndarray:
        return np.asarray(self.b, dtype=float)


class Segment(Strict):
    start_s: NonNegativeFloat
    end_s: PositiveFloat

    @model_validator(mode="after")
    def _ordered(self) -> Segment:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class ReferenceSegment(Segment):
    """AUV1's reference pose η_r(t) = a + b·t over [start_s, end_s] (NED, Euler zyx)."""

    pose: AffineVector


class FormationSegment(Segment):
    """Formation vectors A_i(t) = a + b·t of the followers over [start_s, end_s].

    A_i is the offset of follower i from its own leader's pose: target = η_L + A_i, the
    position part in the NED world frame (paper, Fig. 2a and Table 1).
    """

    vectors: dict[str, AffineVector]


class VehicleSpec(Strict):
    id: Annotated[str, Field(pattern=AGENT_ID_PATTERN)]
    """Agent id; also used in key expressions, so lower-case letters, digits, underscores."""
    leader: str | None = None
    """The agent this one follows; None for the chain head (AUV1), the only one with the reference."""
    initial_pose: Vec6
    """η(0) = [x, y, z, φ, θ, ψ] [m; NED world, rad]."""
    initial_velocity: Vec6 = [0.0] * 6
    """ν(0) = [u, v, w, p, q, r] [m/s, rad/s; body]."""


class ObstacleSpec(Strict):
    """A sphere obstacle; moving ones move at constant velocity."""

    position: Vec3
    """Centre at t = 0 [m; NED world]."""
    velocity: Vec3 = [0.0, 0.0, 0.0]
    """[m/s; NED world]."""
    radius: PositiveFloat
    """r_ob [m]."""

    def position_at(self, t: float) -> np.ndarray:
        return np.asarray(self.position) + np.asarray(self.velocity) * t


class GaussMarkov(Strict):
    std_m_s: NonNegativeFloat = 0.05
    """Stationary standard deviation of each NED component [m/s]."""
    time_constant_s: PositiveFloat = 30.0
    """Correlation time T [s]."""


class CurrentSpec(Strict):
    """Irrotational ocean current (Fossen 2011, §8.3): mean + Gauss-Markov variation."""

    velocity_ned: Vec3 = [0.0, 0.0, 0.0]
    """Mean water velocity [m/s; NED world]."""
    gauss_markov: GaussMarkov | None = None
    """Slow random variation; None for a constant current."""
    estimate: bool = True
    """Controllers estimate the current from their own motion and use it in their model."""


class Weights(Strict):
    """Cost and CLF weights (paper eq. 9 and 10). Defaults: the measured set in
    shared/notes/solver-measurements.md (W_x = diag(10,10,10,5,5,5,1,...), W_u = 0.01·I)."""

    state: Vec12 = [10.0, 10.0, 10.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    """Diagonal of W_ξ (tracking error) [1/m², 1/rad², s²/m², s²/rad²]."""
    input: Vec6 = [0.01] * 6
    """Diagonal of W_u [1/N², 1/(N·m)²]."""
    clf: Vec12 = [1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
    """Diagonal of W_v, the CLF V = e^T W_v e."""
    clf_slack: PositiveFloat = 1.0e3
    """W1 in Λ(s_v) = W1·s_v²."""
    cbf_slack: PositiveFloat = 1.0e2
    """W2 in Γ(s_h) = W2·(s_h − 1)²."""
    range_slack: PositiveFloat = 1.0e4
    """Exact-penalty weight on the communication-range slack [1/m²]; see ``ControllerSpec``."""
    state_bound_slack: PositiveFloat = 1.0e4
    """``rti``: exact-penalty weight on the slack of the roll, pitch and angular-rate bounds
    [1/rad, s/rad] (``agents.rti``); the baseline keeps those bounds hard."""


class SolverOptions(Strict):
    max_solve_time_s: PositiveFloat = 1.0
    """Wall-time cap of one solve in real-time runs; past it the step falls back to the shifted
    previous plan. Lockstep runs and ``swarm simulate`` cap iterations only, so that their results
    do not depend on the machine's load."""
    max_iterations: Annotated[int, Field(ge=1)] = 150
    """IPOPT iteration cap (every mode)."""
    initial_solve_time_s: PositiveFloat = 30.0
    """Cap of the solve at t = 0, before the mission clock starts (cold start)."""
    reuse_first_solve: bool = True
    """``rti`` and ``acados``: keep the converged solve at t = 0 in the solver cache, keyed by
    everything it is computed from (``agents.solution_cache``), and take it from there when a run
    asks for the very same solve again: the same iterate, without the 0.6–0.9 s the paper
    mission's head spends on it. ``false``: always solve."""
    sqp_iterations: Annotated[int, Field(ge=1, le=20)] = 1
    """``rti``: QPs per controller step (1 = a real-time iteration)."""
    sqp_iterations_on_change: Annotated[int, Field(ge=1, le=20)] = 3
    """``rti``: QPs in a step where the problem changed under the plan: the target moved by more
    than ``target_jump_m`` against the last step's (a formation switch), or a CBF sphere came
    on. The shifted plan is then a poor linearization point, and one QP from it a poor step.
    Measured in the bench scenario: tracking RMS 1.2053 → 1.1900 m (1 → 3 QPs at such steps;
    4: 1.1879, 5: 1.1890), p99 step 5.0 → 9.3 ms, the median unchanged."""
    target_jump_m: PositiveFloat = 0.5
    """``rti``: how far [m] the target's position may move against the last step's shifted
    target before the step counts as a change (``sqp_iterations_on_change``)."""
    qp_max_iterations: Annotated[int, Field(ge=1)] = 200
    """``rti``: HPIPM's interior-point iteration cap per QP."""
    qp_mode: Literal["speed_abs", "speed", "balance", "robust"] = "balance"
    """``rti``: HPIPM's preset (its own trade of speed against robustness). ``balance`` factorizes
    by Cholesky and falls back to the slower LQ factorization only where Cholesky fails;
    ``robust`` always takes LQ. Measured side by side in the bench scenario (optimized BLASFEO):
    step median 2.9 ms (11 interior-point iterations) against 3.6 ms (9), RMS 1.2053 against
    1.2044 m, the same single fallback."""
    qp_refinement_steps: Annotated[int, Field(ge=0, le=10)] | None = 0
    """``rti``: HPIPM's iterative refinement steps after each corrector step (``itref_corr_max``);
    ``null``: the preset's own (``balance``: 2, ``robust``: 4). Measured side by side in the
    bench scenario: QP median 1.24 → 1.08 ms and step median 2.59 → 2.37 ms with none, and a
    closed loop the same to the last digit (RMS 1.18975 m, clearance 0.0191 m, one fallback): at
    the QP tolerances above, the refinement never changed a step."""
    qp_initial_barrier: PositiveFloat | None = 300.0
    """``rti``: HPIPM's initial barrier parameter (``mu0``); ``null``: the preset's own
    (``balance``: 10, ``robust``: 100). Measured in the bench scenario: 8.85 interior-point
    iterations a QP against 11.33 with the preset's (30: 10.3; 100: 8.95; 1000: 10.1), RMS
    1.1905 against 1.1898 m, the same clearance (0.0191 m) and single fallback; side by side,
    100 against the preset's, twice each: QP median 1.28 / 1.34 against 1.53 / 1.65 ms, step
    median 2.84 / 2.94 against 3.15 / 3.23 ms. On the paper mission (three vehicles) 300 gave
    1 and 5 fallbacks to auv2 and auv3, against 1 and 4 with the preset's and 2 and 7 with 100."""
    qp_drop_empty_slots: bool = True
    """``rti`` (``qp_interface: direct``): leave an empty CBF slot's row and slack, and an unused
    range row, out of the QP HPIPM is given. They are decoupled from the rest (a zero row without
    bounds; a slack in nothing but its own cost), so the step is the same, from a narrower QP."""
    qp_warm_start: bool = False
    """``rti``: start HPIPM from the previous step's multipliers."""
    hessian_floor: PositiveFloat = 1.0e-4
    """``rti``: smallest eigenvalue each stage's Hessian block is given (its convexification)."""
    qp_interface: Literal["casadi", "direct"] = "direct"
    """``rti``: how HPIPM is called. ``direct``: HPIPM's own OCP QP interface
    (``agents.hpipm``), with only the real boxes and the unused rows masked out. ``casadi``:
    through CasADi's ``conic`` (every variable box-bounded at ±1e4 where it is free)."""
    qp_stationarity_tolerance: PositiveFloat = 1.0e-2
    """``rti``: HPIPM's exit tolerance on the QP's stationarity residual (``tol_stat``).
    One real-time iteration's QP rests on a linearization that is itself one step old; solving
    it tighter than this buys nothing (measured in ``swarm bench``: 18 → 9 interior-point
    iterations a step against HPIPM's robust default of 1e-6, tracking RMS 0.6 % lower)."""
    qp_feasibility_tolerance: PositiveFloat = 1.0e-3
    """``rti``: HPIPM's exit tolerance on the equality, inequality and complementarity
    residuals (``tol_eq``, ``tol_ineq``, ``tol_comp``) [the QP's own units: m, rad, N]."""

    @model_validator(mode="after")
    def _warm_start_needs_casadi(self) -> SolverOptions:
        if self.qp_warm_start and self.qp_interface != "casadi":
            raise ValueError("qp_warm_start is available with qp_interface: casadi only")
        return self


class ControllerSpec(Strict):
    """NMPC-CLF-CBF settings. The paper gives no dt, N, weights, α, γ or r_rb: these defaults
    are the ones measured in shared/notes/solver-measurements.md and the issue's suggestion."""

    solver: Literal["baseline", "rti", "acados"] = "rti"
    """``rti`` (the default): real-time iterations on a structured QP (HPIPM) with compiled stage
    functions (``agents.rti``), some 80 times faster than ``baseline`` a step for a closed loop
    within 5 % of its tracking error (``swarm bench``). ``baseline``: the paper-faithful IPOPT
    (exact Hessian) through CasADi, the reference the fast path is judged against.
    ``acados``: the same stage-wise OCP by acados' SQP-RTI (``agents.acados_rti``), where the
    optional acados is installed; ``swarm bench``'s peer column."""
    horizon: Annotated[int, Field(ge=2, le=200)] = 20
    """N, prediction steps (N·dt = 2 s, about the distance a vehicle needs to stop from 1 m/s)."""
    clf_decay: Annotated[float, Field(gt=0, lt=1)] = 0.1
    """α in V(k+1) ≤ (1 − α)·V(k) + s_v."""
    cbf_decay: Annotated[float, Field(gt=0, le=1)] = 0.1
    """γ in B(k+1) ≥ s_h·(1 − γ)·B(k)."""
    safety_radius_m: PositiveFloat = 0.5
    """r_rb, radius of the AUV's safety sphere (a BlueROV2 is 0.46 × 0.58 × 0.38 m)."""
    weights: Weights = Weights()
    input_cost: Literal["equilibrium", "absolute"] = "equilibrium"
    """``absolute``: the paper's τᵀW_uτ. ``equilibrium``: (τ − τ_eq)ᵀW_u(τ − τ_eq), τ_eq the thrust that
    holds the target's velocity against drag, current and net buoyancy (no steady tracking lag)."""
    force_limit_n: PositiveFloat = 50.0
    """|τ_x|, |τ_y|, |τ_z| ≤ this [N] (inside what the eight T200s can give)."""
    torque_limit_nm: PositiveFloat = 10.0
    """|τ_φ|, |τ_θ|, |τ_ψ| ≤ this [N·m]."""
    linear_speed_limit_m_s: PositiveFloat = 2.0
    """|u|, |v|, |w| ≤ this [m/s]."""
    angular_speed_limit_rad_s: PositiveFloat = 1.5
    """|p|, |q|, |r| ≤ this [rad/s]."""
    attitude_limit_rad: Annotated[float, Field(gt=0, lt=1.5)] = 1.0
    """|φ|, |θ| ≤ this [rad]: keeps the Euler-angle singularity at θ = ±π/2 away."""
    reference_attitude_limit_rad: Annotated[float, Field(gt=0, lt=1.5)] = 0.6
    """Roll and pitch references (and formation targets) are clipped to ± this [rad]."""
    leader_prediction: Literal["hold", "extrapolate", "plan"] = "extrapolate"
    """How a follower uses ξ_L over its horizon: ``hold`` freezes it (the paper), ``extrapolate``
    predicts it at constant velocity (a held target lags a moving leader), ``plan`` follows the
    leader's own predicted path, which every agent then transmits (``plan_points`` points)."""
    plan_points: Annotated[int, Field(ge=2, le=64)] = 6
    """With ``plan``: points of the predicted path sent, evenly spread over the horizon."""
    broadcast_period_s: PositiveFloat | None = None
    """Seconds between an agent's acoustic broadcasts; None: every control step. A modem of a few
    kbit/s cannot carry 10 broadcasts a second (see link_emulator/settings.py)."""
    avoid_vehicles: bool = True
    """Keep clear of every vehicle heard from, with the same CBF as for obstacles."""
    max_heard_vehicles: Annotated[int, Field(ge=0, le=32)] = 3
    """CBF slots for heard vehicles (nearest first)."""
    max_obstacles: Annotated[int, Field(ge=0, le=32)] = 3
    """CBF slots for sensed obstacles (nearest first)."""
    solver_options: SolverOptions = SolverOptions()
    safety_filter: bool = True
    """Guard every applied input with a one-step CBF filter (a small QP)."""
    range_margin_m: NonNegativeFloat = 0.5
    """The OCP keeps followers within d_c − this of their predicted leader: the leader's motion
    that a prediction misses within a step must not break the link."""
    leader_timeout_s: PositiveFloat = 10.0
    """A follower predicts its leader from the last message for this long, then holds position."""
    vehicle_prediction_limit_s: PositiveFloat = 5.0
    """A heard vehicle is predicted at constant velocity for at most this long past its last message."""


class TimingSpec(Strict):
    control_dt_s: PositiveFloat = 0.1
    """Δt of the controller (paper eq. rk4)."""
    plant_dt_s: PositiveFloat = 0.01
    """Integration step of the truth simulation; must divide control_dt_s."""

    @model_validator(mode="after")
    def _divides(self) -> TimingSpec:
        ratio = self.control_dt_s / self.plant_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"plant_dt_s ({self.plant_dt_s}) must divide control_dt_s ({self.control_dt_s})")
        return self


class MetricsSpec(Strict):
    settle_s: NonNegativeFloat = 20.0
    """RMS tracking error is taken over t ≥ settle_s."""
    transient_s: NonNegativeFloat = 10.0
    """Steady windows exclude this long after a switch of reference or formation segment."""
    obstacle_margin_m: NonNegativeFloat = 2.0
    """Steady windows exclude times when the reference lies within r_ob + r_rb + this of an obstacle."""


class NetworkSpec(Strict):
    """Where the run's Zenoh network is. By default ``swarm run`` hosts a router on 127.0.0.1."""

    router: str | None = None
    """Join this existing Zenoh router (``tcp/HOST:PORT``) instead of hosting one on loopback."""
    command_period_s: PositiveFloat = 1.0
    """The coordinator sends AUV1 its reference and formation schedule this often."""
    agent_silence_s: PositiveFloat = 60.0
    """An agent whose liveliness token is still up but that reports no step done for this long
    (lockstep: seconds of wall time; real time: of mission time) is counted lost, as one whose
    token disappeared (a hung computer). Longer than the slowest single solve seen (~25 s)."""
    command_horizon_s: PositiveFloat = 10.0
    """Each command covers the next this many seconds only: AUV1 that loses the coordinator flies
    to the end of what it was last sent and holds there."""


FAULT_KINDS = ("kill", "freeze", "link-down", "solver-fail", "drop-coordinator")
PROCESS_FAULT_KINDS = ("kill", "freeze")
"""Faults that act on a vehicle's process, so only ``swarm run`` can inject them."""
FAULT_SYNTAX = (
    "kill:AGENT@T, freeze:AGENT@T+D, link-down:A-B@T+D, solver-fail:AGENT@T+D, drop-coordinator@T "
    "(T, D in seconds of mission time)"
)


class FaultSpec(Strict):
    """A fault injected into a ``swarm run``, at mission time ``at_s``.

    - ``kill``: the agent's process is killed (SIGKILL) by the launcher;
    - ``freeze``: the agent's process is stopped (SIGSTOP) for ``duration_s`` seconds of wall
      time (in lockstep the mission clock waits for it), then continued;
    - ``link-down``: the acoustic link between ``link[0]`` and ``link[1]`` carries nothing, either
      way, for ``duration_s`` seconds of mission time (the link emulator drops it);
    - ``solver-fail``: the agent's solver fails every step for ``duration_s`` seconds;
    - ``drop-coordinator``: the base computer goes silent: no command reaches AUV1 after ``at_s``
      (the mission clock, which stands for physical time, goes on)."""

    kind: Literal["kill", "freeze", "link-down", "solver-fail", "drop-coordinator"]
    at_s: NonNegativeFloat
    duration_s: PositiveFloat | None = None
    agent: str | None = None
    link: tuple[str, str] | None = None

    @model_validator(mode="after")
    def _fields_of_kind(self) -> FaultSpec:
        needs = {
            "agent": self.kind in ("kill", "freeze", "solver-fail"),
            "link": self.kind == "link-down",
            "duration_s": self.kind in ("freeze", "link-down", "solver-fail"),
        }
        for name, needed in needs.items():
            if needed != (getattr(self, name) is not None):
                raise ValueError(f"a {self.kind} fault {'needs' if needed else 'takes no'} {name}")
        if self.link is not None and self.link[0] == self.link[1]:
            raise ValueError(f"link {self.link}: a link joins two different agents")
        return self

    def active(self, t: float) -> bool:
        """Whether the fault is in force at mission time t (a kill or a drop stays)."""
        if t < self.at_s - 1e-9:
            return False
        return self.duration_s is None or t < self.at_s + self.duration_s - 1e-9

    def label(self) -> str:
        """The fault in ``--fault`` syntax."""
        target = {"kill": self.agent, "freeze": self.agent, "solver-fail": self.agent}.get(self.kind)
        if self.link is not None:
            target = f"{self.link[0]}-{self.link[1]}"
        when = f"{self.at_s:g}" + (f"+{self.duration_s:g}" if self.duration_s is not None else "")
        return f"{self.kind}{':' + target if target else ''}@{when}"


def parse_fault(text: str) -> dict:
    """``--fault`` syntax to a fault's fields (validated as a ``FaultSpec`` with the mission)."""
    head, at, when = text.partition("@")
    kind, _, target = head.partition(":")
    if not at or kind not in FAULT_KINDS:
        raise ValueError(f"fault {text!r}: expected one of {FAULT_SYNTAX}")
    start, plus, duration = when.partition("+")
    try:
        fields: dict = {"kind": kind, "at_s": float(start)}
        if plus:
            fields["duration_s"] = float(duration)
    except ValueError:
        raise ValueError(f"fault {text!r}: times must be numbers of seconds ({FAULT_SYNTAX})") from None
    if kind == "link-down":
        a, dash, b = target.partition("-")
        if not dash or not a or not b:
            raise ValueError(f"fault {text!r}: a link is written A-B, e.g. link-down:auv1-auv2@60+15")
        fields["link"] = [a, b]
    elif target:
        fields["agent"] = target
    return fields


class Mission(Strict):
    version: Literal[1]
    """Schema version of this file."""
    name: str
    duration_s: PositiveFloat
    seed: int = 0
    """Seeds every random process (current, link losses) so a run is reproducible."""
    timing: TimingSpec = TimingSpec()
    team: Annotated[list[VehicleSpec], Field(min_length=1)]
    reference: Annotated[list[ReferenceSegment], Field(min_length=1)]
    formation: list[FormationSegment] = []
    obstacles: list[ObstacleSpec] = []
    current: CurrentSpec = CurrentSpec()
    controller: ControllerSpec = ControllerSpec()
    communication_range_m: PositiveFloat = 20.0
    """d_c, acoustic communication range (paper eq. 3)."""
    sensing_range_m: PositiveFloat = 15.0
    """Obstacles farther than this from a vehicle are not sensed by it [m]."""
    metrics: MetricsSpec = MetricsSpec()
    link: LinkSettings = LinkSettings()
    """The acoustic channel between vehicles (``link_emulator.settings``)."""
    network: NetworkSpec = NetworkSpec()
    faults: list[FaultSpec] = []
    """Faults injected into ``swarm run`` (``--fault`` adds more); ``FaultSpec``."""
    security: SecuritySpec = SecuritySpec()
    """Authentication, access control and TLS on the run's Zenoh network (``swarm.security``);
    relative paths are relative to the mission file."""

    @field_validator("version", "seed", mode="before")
    @classmethod
    def _whole_number(cls, value: object) -> object:
        # YAML's `true` and `1.0` compare equal to 1; a version or seed must be written as an integer.
        if type(value) is not int:
            raise ValueError(f"expected an integer, got {value!r}")
        return value

    @field_validator("reference", "formation")
    @classmethod
    def _segments_in_order(cls, segments: list[Segment]) -> list[Segment]:
        for i in range(1, len(segments)):
            if segments[i].start_s < segments[i - 1].end_s - 1e-9:
                raise ValueError(
                    f"segment {i} starts at {segments[i].start_s} s, before segment {i - 1} "
                    f"ends at {segments[i - 1].end_s} s: segments must be in time order, not overlapping"
                )
        return segments

    @model_validator(mode="after")
    def _team_is_a_chain(self) -> Mission:
        ids = [v.id for v in self.team]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"team: duplicate ids {duplicates}")
        reserved = sorted(set(ids) & RESERVED_IDS)
        if reserved:
            raise ValueError(f"team: ids {reserved} are reserved for the runtime ({sorted(RESERVED_IDS)})")
        heads = [v.id for v in self.team if v.leader is None]
        if len(heads) != 1:
            raise ValueError(f"team: exactly one vehicle must have no leader (the chain head), found {heads}")
        for v in self.team:
            if v.leader is not None and v.leader not in ids:
                raise ValueError(f"team: {v.id}.leader is {v.leader!r}, which is not in the team")
            if v.leader == v.id:
                raise ValueError(f"team: {v.id} cannot lead itself")
        followers_of: dict[str, list[str]] = {}
        for v in self.team:
            if v.leader is not None:
                followers_of.setdefault(v.leader, []).append(v.id)
        for leader, followers in followers_of.items():
            if len(followers) > 1:
                raise ValueError(f"team: {leader} leads {followers}; a chain has one follower per leader")
        if len(self.chain_order()) != len(ids):
            raise ValueError("team: the leader links do not form one chain from the head")
        positions = np.array([v.initial_pose[:3] for v in self.team])
        r_rb = self.controller.safety_radius_m
        for i in range(len(ids)):
            for j in range(i + 1, len(ids)):
                d = float(np.linalg.norm(positions[i] - positions[j]))
                if d < 2 * r_rb:
                    raise ValueError(
                        f"team: {ids[i]} and {ids[j]} start {d:.2f} m apart, "
                        f"closer than 2·r_rb = {2 * r_rb} m"
                    )
        for seg_index, seg in enumerate(self.formation):
            for vid in seg.vectors:
                if vid not in ids or vid == heads[0]:
                    raise ValueError(f"formation[{seg_index}].vectors: {vid!r} is not a follower in the team")
        followers = [v.id for v in self.team if v.leader is not None]
        if followers:
            first = self.formation[0] if self.formation else None
            missing = [f for f in followers if first is None or first.start_s > 0 or f not in first.vectors]
            if missing:
                raise ValueError(
                    f"formation: followers {missing} have no formation vector at t = 0; the first "
                    "formation segment must start at 0 s and name every follower"
                )
        if self.reference[0].start_s > 0:
            raise ValueError("reference: the first segment must start at 0 s")
        for index, fault in enumerate(self.faults):
            named = [fault.agent] if fault.agent is not None else list(fault.link or ())
            unknown = [agent for agent in named if agent not in ids]
            if unknown:
                raise ValueError(f"faults[{index}] ({fault.label()}): {unknown} not in the team {ids}")
            if fault.at_s >= self.duration_s:
                raise ValueError(
                    f"faults[{index}] ({fault.label()}): at {fault.at_s} s, not within the "
                    f"{self.duration_s} s mission"
                )
        return self

    # ---- derived views -------------------------------------------------------------------
    def chain_order(self) -> list[str]:
        """Agent ids from the chain head down."""
        by_leader = {v.leader: v.id for v in self.team}
        order: list[str] = []
        current: str | None = None
        while current in by_leader and len(order) <= len(self.team):
            current = by_leader[current]
            order.append(current)
        return order

    def vehicle(self, agent_id: str) -> VehicleSpec:
        for v in self.team:
            if v.id == agent_id:
                return v
        raise KeyError(f"no agent {agent_id!r} in mission {self.name!r}; agents: {[v.id for v in self.team]}")

    @property
    def head(self) -> str:
        return self.chain_order()[0]

    def followers_below(self, agent_id: str) -> list[str]:
        order = self.chain_order()
        return order[order.index(agent_id) + 1 :]

    def reference_at(self, t: float) -> tuple[np.ndarray, np.ndarray, int]:
        """AUV1's reference at time t: pose η_r [m, rad; NED], its rate [m/s, rad/s; NED/Euler],
        and the segment index. Past the last segment the final pose is held (rate zero)."""
        return reference_at(self.reference, t)

    def reference_along(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``reference_at`` at each of ``times`` [s] (M,) at once: shapes (M, 6), (M, 6), (M,)."""
        return reference_along(self.reference, times)

    def formation_along(self, agent_id: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``formation_at`` at each of ``times`` [s] (M,) at once: shapes (M, 6), (M, 6), (M,)."""
        return formation_along(self.formation, agent_id, times)

    def formation_at(self, agent_id: str, t: float) -> tuple[np.ndarray, np.ndarray, int]:
        """A_i(t) of a follower [m; NED, rad], its rate, and the formation segment index (−1 with
        no segment yet: a zero vector). Past the last segment that names it, the last value is held."""
        return formation_at(self.formation, agent_id, t)

    def process_faults(self) -> list[FaultSpec]:
        """The faults only ``swarm run`` can inject (``PROCESS_FAULT_KINDS``)."""
        return [f for f in self.faults if f.kind in PROCESS_FAULT_KINDS]

    def link_outages(self) -> list[tuple[str, str, float, float]]:
        """(a, b, start [s], end [s]) of every ``link-down`` fault."""
        return [
            (f.link[0], f.link[1], f.at_s, f.at_s + f.duration_s)
            for f in self.faults
            if f.kind == "link-down" and f.link is not None and f.duration_s is not None
        ]

    def solver_failure_windows(self, agent_id: str) -> list[tuple[float, float]]:
        """(start [s], end [s]) of every ``solver-fail`` fault on ``agent_id``."""
        return [
            (f.at_s, f.at_s + f.duration_s)
            for f in self.faults
            if f.kind == "solver-fail" and f.agent == agent_id and f.duration_s is not None
        ]

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.timing.control_dt_s))


def _affine_schedule_along(
    segments: list[tuple[Segment, AffineVector]], times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values (M, 6), rates (M, 6) and segment indices (M,) in force at each of ``times`` (M,).
    A segment covers (start, end] (Table 1's "30 < t ≤ 70"); the first also covers its start.
    Between or after segments the last value reached is held."""
    times = np.asarray(times, dtype=float)
    index = np.zeros(len(times), dtype=int)
    for i, (segment, _) in enumerate(segments[1:], start=1):
        index[times > segment.start_s] = i
    a = np.array([vector.a for _, vector in segments], dtype=float)[index]
    b = np.array([vector.b for _, vector in segments], dtype=float)[index]
    end = np.array([segment.end_s for segment, _ in segments])[index]
    held = times > end
    values = a + b * np.where(held, end, times)[:, None]
    rates = np.where(held[:, None], 0.0, b)
    return values, rates, index


def _affine_schedule_at(
    segments: list[tuple[Segment, AffineVector]], t: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Value, rate and index of the segment in force at t (``_affine_schedule_along``)."""
    values, rates, index = _affine_schedule_along(segments, np.array([t]))
    return values[0], rates[0], int(index[0])


def reference_at(segments: list[ReferenceSegment], t: float) -> tuple[np.ndarray, np.ndarray, int]:
    """η_r(t), its rate and the segment index, from a list of reference segments."""
    return _affine_schedule_at([(s, s.pose) for s in segments], t)


def reference_along(
    segments: list[ReferenceSegment], times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``reference_at`` at each of ``times`` [s] (M,) at once: shapes (M, 6), (M, 6), (M,)."""
    return _affine_schedule_along([(s, s.pose) for s in segments], times)


def formation_at(
    segments: list[FormationSegment], agent_id: str, t: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """A_i(t), its rate and the segment index (−1 before any segment names the agent: zero)."""
    values, rates, index = formation_along(segments, agent_id, np.array([t]))
    return values[0], rates[0], int(index[0])


def formation_along(
    segments: list[FormationSegment], agent_id: str, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``formation_at`` at each of ``times`` [s] (M,) at once: shapes (M, 6), (M, 6), (M,)."""
    times = np.asarray(times, dtype=float)
    named = [(s, s.vectors[agent_id]) for s in segments if agent_id in s.vectors]
    if not named:
        return np.zeros((len(times), 6)), np.zeros((len(times), 6)), np.full(len(times), -1)
    values, rates, index = _affine_schedule_along(named, times)
    before = times < named[0][0].start_s
    values[before], rates[before], index[before] = 0.0, 0.0, -1
    return values, rates, index


class MissionError(Exception):
    """A mission file that cannot be used; the message names the file and the field."""


def _format_validation_error(path: Path, error: ValidationError) -> str:
    lines = [f"{path}: invalid mission file ({error.error_count()} problem(s))"]
    for item in error.errors():
        location = ".".join(str(part) for part in item["loc"]) or "(top level)"
        message = item["msg"].removeprefix("Value error, ")
        lines.append(f"  {location}: {message}")
    return "\n".join(lines)


def apply_overrides(data: dict, overrides: list[str], source: Path) -> dict:
    """``key.sub=value`` settings (value in YAML) applied over a mission's data, e.g.
    ``controller.leader_prediction=plan`` or ``link={preset: modem}``."""
    data = dict(data)
    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep or not path.strip():
            raise MissionError(f"{source}: override {item!r}: expected KEY=VALUE, e.g. link.preset=modem")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise MissionError(f"{source}: override {item!r}: value is not YAML: {exc}") from None
        node = data
        parts = path.strip().split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = {}
            elif not isinstance(child, dict):
                raise MissionError(f"{source}: override {item!r}: {part} is not a section")
            node[part] = dict(child)
            node = node[part]
        node[parts[-1]] = value
    return data


def dump_mission(mission: Mission, path: Path) -> None:
    """Write a mission (e.g. one with overrides applied) as a mission file that loads back equal."""
    path.write_text(yaml.safe_dump(mission.model_dump(mode="json"), sort_keys=False))


def _merged(base: dict, changes: dict) -> dict:
    """``base`` with ``changes`` over it: mappings merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in changes.items():
        out[key] = (
            _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


def _read_mission_data(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    """A mission file's mapping, with ``extends: OTHER.yaml`` (relative to the file) resolved: the
    other file's data with this file's over it."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MissionError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise MissionError(f"{path}: a mission file must be a YAML mapping, got {type(data).__name__}")
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise MissionError(f"{path}: extends: expected the path of a mission file, got {base!r}")
    base_path = (path.parent / base).resolve()
    if base_path in seen or base_path == path.resolve():
        raise MissionError(f"{path}: extends: {base} extends itself (through {[str(p) for p in seen]})")
    return _merged(_read_mission_data(base_path, (*seen, path.resolve())), data)


def _security_paths_resolved(data: dict, base: Path) -> dict:
    """The security section's file paths made absolute, relative to the mission file's folder, so
    that the run's copy of the mission (in its output folder) still finds them."""
    security = data.get("security")
    if not isinstance(security, dict):
        return data

    def absolute(value: object) -> object:
        return str(base / value) if isinstance(value, str) and not Path(value).is_absolute() else value

    security = dict(security)
    if "credentials_file" in security:
        security["credentials_file"] = absolute(security["credentials_file"])
    if isinstance(security.get("tls"), dict):
        security["tls"] = {k: absolute(v) if k.endswith("_file") else v for k, v in security["tls"].items()}
    return {**data, "security": security}


def load_mission(
    path: str | Path, overrides: list[str] | None = None, faults: list[str] | None = None
) -> Mission:
    """Read and validate a mission file (with optional ``KEY=VALUE`` overrides and ``--fault``
    faults added to its own); raise MissionError with a readable message."""
    path = Path(path)
    data = _read_mission_data(path)
    data = _security_paths_resolved(data, path.resolve().parent)
    if overrides:
        data = apply_overrides(data, overrides, path)
    if faults:
        try:
            added = [parse_fault(text) for text in faults]
        except ValueError as exc:
            raise MissionError(f"{path}: --fault: {exc}") from None
        data = {**data, "faults": list(data.get("faults") or []) + added}
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(_format_validation_error(path, exc)) from None


def mission_from_dict(data: dict) -> Mission:
    return Mission.model_validate(data)
