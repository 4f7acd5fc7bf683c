"""The mission file: its schema (pydantic, unknown keys rejected, versioned) and its loading.

A mission says who is in the team and in what chain, what AUV1 is to track, which formation
each follower is to hold and when, what is in the water (obstacles, current), how the
controllers are tuned, and how results are judged. Every default is written here, with its reason.

All positions are [m; NED world], velocities [m/s; NED world] unless said otherwise, angles
[rad], times [s] from mission start.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from link_emulator.settings import LinkSettings
from swarm.mission.controller import ControllerSpec
from swarm.mission.faults import PROCESS_FAULT_KINDS, FaultSpec
from swarm.mission.fields import (
    AGENT_ID_PATTERN,
    MAX_TEAM,
    RESERVED_IDS,
    NonNegativeFloat,
    PositiveFloat,
    Vec3,
    Vec6,
)
from swarm.mission.schedules import (
    FormationSegment,
    ReferenceSegment,
    Segment,
    formation_along,
    formation_at,
    reference_along,
    reference_at,
)
from swarm.mission.security import SecuritySpec
from swarm.strict import Strict

SCHEMA_VERSION = 1
WHOLE_STEPS_TOLERANCE = 1e-6
"""How far duration_s / control_dt_s may be from a whole number [control periods, relative to
their count], for decimal periods such as 0.1 s that a float does not hold exactly."""


class VehicleSpec(Strict):
    """One vehicle of the team: its place in the chain and its initial state."""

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
    """First-order Gauss-Markov variation of the current about its mean, each NED component apart."""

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


MAX_PLANT_STEPS = 1000
"""Plant integration steps per control step at most: RK4 at a millisecond already resolves the
vehicle's fastest dynamics, and finer steps only make a run take hours."""


class TimingSpec(Strict):
    """The controller's period and the truth simulation's integration step."""

    control_dt_s: PositiveFloat = 0.1
    """Δt of the controller (paper eq. rk4)."""
    plant_dt_s: PositiveFloat = 0.01
    """Integration step of the truth simulation; must divide control_dt_s, at most
    ``MAX_PLANT_STEPS`` times."""

    @property
    def plant_steps(self) -> int:
        """The plant's integration steps in one control step."""
        return round(self.control_dt_s / self.plant_dt_s)

    @model_validator(mode="after")
    def _divides(self) -> TimingSpec:
        ratio = self.control_dt_s / self.plant_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"plant_dt_s ({self.plant_dt_s}) must divide control_dt_s ({self.control_dt_s})")
        if round(ratio) > MAX_PLANT_STEPS:
            raise ValueError(
                f"plant_dt_s ({self.plant_dt_s}) gives {round(ratio)} plant steps a control step; "
                f"at most {MAX_PLANT_STEPS} (plant_dt_s >= {self.control_dt_s / MAX_PLANT_STEPS:g} s)"
            )
        return self


class MetricsSpec(Strict):
    """How the results judge tracking: which times the steady RMS tracking error leaves out."""

    settle_s: NonNegativeFloat = 20.0
    """RMS tracking error is taken over t ≥ settle_s."""
    transient_s: NonNegativeFloat = 10.0
    """Steady windows exclude this long after a switch of an agent's nominal target (the
    reference plus the formation vectors of the chain down to it: a switch of a vector above a
    follower moves its target too), plus the catch-up time: the target's position jump over the
    speed the vehicle can gain on it (``linear_speed_limit_m_s`` less the target's speed, at
    least a tenth of the bound). No controller within the speed bound is there sooner."""
    switch_jump_m: NonNegativeFloat = 0.01
    """A change of segment is a switch only where the scheduled pose jumps by more than this
    [m; rad for the angles] or its rate by more than ``switch_rate_jump_m_s``: a path written as
    many continuous affine pieces has no switch at their joints."""
    switch_rate_jump_m_s: NonNegativeFloat = 0.3
    """The rate jump [m/s; rad/s for the angles] that makes a change of segment a switch. A
    curve written as straight pieces turns its velocity at each joint by about v²·T/R (speed v,
    pieces of T seconds, radius R: 0.25 m/s at 1 m/s, 2 s, 8 m, the tightest curve of the
    campaign spec), below this; a change of speed by half a metre a second, or of heading by
    more than about 17° at 1 m/s, is above it. The end of the last segment, where the pose is
    held, counts too."""
    obstacle_margin_m: NonNegativeFloat = 2.0
    """Steady windows exclude times when the agent's target lies within r_ob + r_rb + this of an
    obstacle; a follower's also exclude such times of any vehicle above it in the chain (its
    target is its leader's true position, pushed off the path by the avoidance), each followed
    by ``transient_s``."""


class NetworkSpec(Strict):
    """Where the run's Zenoh network is. By default ``swarm run`` hosts a router on 127.0.0.1."""

    router: str | None = None
    """Join this existing Zenoh router (``tcp/HOST:PORT``) instead of hosting one on loopback."""
    command_period_s: PositiveFloat = 1.0
    """The coordinator sends AUV1 its reference and formation schedule this often."""
    agent_silence_s: PositiveFloat = 60.0
    """An agent whose liveliness token is still up but that reports no step done for this long
    (lockstep: seconds of wall time; real time: of mission time) is counted lost, as one whose
    token disappeared (a hung computer). Longer than the slowest single solve a vehicle may
    take (the baseline's IPOPT can take tens of seconds)."""
    command_horizon_s: PositiveFloat = 10.0
    """Each command covers the next this many seconds only: AUV1 that loses the coordinator flies
    to the end of what it was last sent and holds there."""


class Mission(Strict):
    """A mission: the team and its chain, what AUV1 tracks, the formation each follower holds and
    when, what is in the water, how the controllers are tuned and how the results are judged."""

    version: Literal[1]
    """Schema version of this file."""
    name: str
    """The mission's name, in the results and the recording."""
    duration_s: PositiveFloat
    """Length of the mission [s], a whole number of control periods: the run has
    duration_s / timing.control_dt_s control steps."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Seeds every random process (current, link losses) so a run is reproducible; 0 or more."""
    timing: TimingSpec = TimingSpec()
    """Control period and integration step."""
    team: Annotated[list[VehicleSpec], Field(min_length=1, max_length=MAX_TEAM)]
    """The vehicles; their ``leader`` links form one chain from the head."""
    reference: Annotated[list[ReferenceSegment], Field(min_length=1)]
    """AUV1's reference, in time order; the first segment starts at 0 s."""
    formation: list[FormationSegment] = []
    """The followers' formation vectors, in time order; the first segment starts at 0 s and names
    every follower (none needed for a team of one)."""
    obstacles: list[ObstacleSpec] = []
    """Sphere obstacles, static or moving."""
    current: CurrentSpec = CurrentSpec()
    """The ocean current; none by default."""
    controller: ControllerSpec = ControllerSpec()
    """Every vehicle's NMPC-CLF-CBF controller and its solver."""
    communication_range_m: PositiveFloat = 20.0
    """d_c, acoustic communication range (paper eq. 3)."""
    sensing_range_m: PositiveFloat = 15.0
    """Obstacles farther than this from a vehicle are not sensed by it [m]."""
    metrics: MetricsSpec = MetricsSpec()
    """How the results judge tracking."""
    link: LinkSettings = LinkSettings()
    """The acoustic channel between vehicles (``link_emulator.settings``)."""
    network: NetworkSpec = NetworkSpec()
    """The run's Zenoh network and the coordinator's timing (``swarm run``)."""
    faults: list[FaultSpec] = []
    """Faults injected into ``swarm run`` (``--fault`` adds more); ``FaultSpec``."""
    security: SecuritySpec = SecuritySpec()
    """Authentication, access control and TLS on the run's Zenoh network (``swarm.runtime.security``);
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
        for ob_index, (centre, radius) in enumerate(self.obstacle_spheres(0.0)):
            for vid, position in zip(ids, positions, strict=True):
                d = float(np.linalg.norm(position - centre))
                if d < radius + r_rb:
                    raise ValueError(
                        f"team: {vid} starts {d:.2f} m from obstacles[{ob_index}]'s centre, inside its "
                        f"radius + r_rb = {radius + r_rb:g} m (a collision from t = 0)"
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
        dt = self.timing.control_dt_s
        periods = self.duration_s / dt
        if abs(periods - round(periods)) > WHOLE_STEPS_TOLERANCE * max(1.0, periods) or round(periods) < 1:
            # A mission flies whole control steps: rounding would change its length unsaid.
            shorter, longer = math.floor(periods) * dt, math.ceil(periods) * dt
            choices = f"{longer:g}" if shorter <= 0 else f"{shorter:g} or {longer:g}"
            raise ValueError(
                f"duration_s ({self.duration_s:g}) is not a whole number of control periods "
                f"(timing.control_dt_s = {dt:g}): {periods:g} of them; make it {choices}"
            )
        mac = self.link.resolve().mac
        if mac != "none" and self.controller.broadcast_period_s is not None:
            raise ValueError(
                f"controller.broadcast_period_s: under link mac {mac!r} the MAC's schedule decides when "
                "a vehicle transmits; leave broadcast_period_s unset (null), or set link.mac: none"
            )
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
    def obstacle_spheres(self, t: float) -> list[tuple[np.ndarray, float]]:
        """Every obstacle at mission time ``t``: centre [m; NED world], (3,), and radius [m]."""
        return [(ob.position_at(t), float(ob.radius)) for ob in self.obstacles]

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
