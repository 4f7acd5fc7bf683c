"""One AUV's per-step logic, pure and transport-free (shared by ``swarm simulate`` and ``swarm agent``).

``AuvAgent.act`` is one pass of the loop of Algorithm 1 of the paper (Nguyen, McIlvanna, Close,
Van, "Real-Time Reconfiguration and Connectivity Maintenance for AUVs Network Under External
Disturbances using Distributed Nonlinear Model Predictive Control"), block by block:

    measure    ξ_fb ← StateFeedback(), and the water-current estimate
    commands   ξ_r / ξ_L, A_i ← Commands()        → the tracking target
    sensors    φ_ob,i ← Sensors                    → the CBF spheres
    assemble   P_i ← (ξ_fb, ξ_r / ξ_L, A_i, φ_ob,i)
    solve      τ*_iN ← NMPC(P_i, Ξ^m);  τ*(k) its first input
    guard      τ ← SafetyFilter(τ*(k))
    apply      ApplyInput(τ)
    shift      Ξ^m ← Shift(ξ*_N, τ*_N), and the plan the next broadcasts carry

Around the step: ``receive`` takes what the link delivered (the coordinator's command for the
head, the broadcasts of the other vehicles), ``transmit`` builds the acoustic broadcast (own
state, the formation vectors relayed down the chain, paper Fig. 2b), ``update_team`` re-attaches
a follower past lost vehicles or holds it, and ``brief`` makes the first, converged solve before
the mission clock starts. The driver integrates the plant with τ and moves messages between
agents. An agent never reads another agent's true state: only messages.

Supporting modules: ``agents.knowledge`` (what the agent was told, the relay, the chain search),
``agents.targets`` (the tracking targets), ``agents.spheres`` (sensing and the CBF spheres).
"""

from __future__ import annotations

import time
from collections.abc import Collection, Iterable
from dataclasses import dataclass

import numpy as np

from agents.control.controller import ControlStep
from agents.control.estimator import CurrentEstimator
from agents.control.factory import make_controller
from agents.control.injection import InjectedSolverFailures
from agents.control.ocp import OcpParameters
from agents.control.safety_filter import SafetyFilter
from agents.knowledge import FormationSchedule, Knowledge, composed_entry, in_reach, nearest_live_above
from agents.spheres import SensedObstacle, Spheres, cbf_slots, cbf_spheres, sense_obstacles
from agents.targets import governed_target, hold_pose_of, hold_target, leader_target, reference_target
from agents.vehicle.model import VehicleModel, wrap_angle
from agents.vehicle.thrusters import ThrusterAllocation
from link_emulator.mac import mac_schedule
from swarm.mission import Mission
from swarm.wire import Broadcast, Command, FormationEntry, Message, pack_plan
from swarm.wire.acoustic import state_gap_cycles
from swarm.wire.schedule import briefed_entries

__all__ = ["AuvAgent", "Decision", "Knowledge", "SensedObstacle", "Spheres", "cbf_slots", "sense_obstacles"]


RANGE_CLOSING_SPEED_M_S = 0.5
"""How fast the range radius closes in on a follower that a late leader message finds beyond d_c
less the age margin [m/s]: a quarter of the paper vehicle's 2 m/s bound, so that closing the gap
is within reach while the leader moves on (``AuvAgent._range_m``)."""


@dataclass(frozen=True)
class _RangeFloor:
    """What ``AuvAgent._range_m`` keeps from one step to the next."""

    message: tuple[str, int]
    """The leader message (sender, step) the floor was set under."""
    floor: float
    """The range radius's floor [m]."""
    t: float
    """Mission time [s]."""
    distance: float
    """The follower's distance to the predicted leader then [m]."""


@dataclass
class Decision:
    """What the agent decided at one step, with the telemetry the recorder keeps."""

    tau: np.ndarray
    """Input to apply, after the safety filter [N, N·m; body], (6,)."""
    target: np.ndarray
    """Tracking target at stage 0: pose [m; NED, rad], velocities [m/s, rad/s; body], (12,)."""
    mode: str
    """``track`` or ``hold``."""
    step: ControlStep
    """The controller's step: its plan, slacks, status and solve time."""
    filter_active: bool
    """Whether the safety filter changed the controller's input."""
    current_estimate_ned: np.ndarray
    """Estimated water velocity [m/s; NED], (3,)."""
    leader_message_age_s: float
    """Age of the leader message used [s]; NaN for the head or when none was heard."""
    leader: str = "-"
    """The vehicle followed ("-" for the head, or the nearest live one while holding detached)."""


class AuvAgent:
    """One AUV's controller side: what it knows, whom it follows, its NMPC, safety filter and
    current estimator. The plant and the transport belong to the driver."""

    def __init__(
        self,
        mission: Mission,
        agent_id: str,
        model: VehicleModel | None = None,
        cbf_slack_nonnegative: bool = True,
        realtime: bool = False,
    ) -> None:
        """``cbf_slack_nonnegative=False`` drops s_h ≥ 0 from the OCP: only to show what it guards.
        ``realtime``: solves are capped in wall time too (see ``NmpcController``)."""
        self.mission = mission
        self.id = agent_id
        self.spec = mission.controller
        self.mission_leader = mission.vehicle(agent_id).leader
        """The leader the mission file gives; ``None`` for the chain head."""
        self.leader_id = self.mission_leader
        """The leader followed now: the mission's, or after a loss the nearest live one up the chain."""
        self.offset_chain: tuple[str, ...] = (agent_id,)
        """Whose formation vectors, summed, give this agent's offset from ``leader_id``: its own,
        after those of the lost vehicles between them (offsets compose along the chain)."""
        self.detached = False
        """True while the leader is lost and no live vehicle up the chain can be followed: hold."""
        self.reconfigurations: list[dict[str, object]] = []
        self.solver_failure_windows = mission.solver_failure_windows(agent_id)
        """(start, end) [s] of injected solver failures (``solver-fail`` faults)."""
        self.below = mission.followers_below(agent_id)
        self.dt = mission.timing.control_dt_s
        link = mission.link.resolve()
        self.formation_ahead = link.formation_ahead
        """Upcoming formation segments relayed per follower ahead of their start (``link``)."""
        self.mac = mac_schedule(link, mission.chain_order(), mission.communication_range_m, mission.seed)
        """The medium-access schedule (``link_emulator.mac``) the channel also follows; None: no MAC."""
        self.age_bound_s = (
            None
            if self.mac is None
            else self.mac.cycle_s * state_gap_cycles(mission, link)
            + self.mac.slot_s
            + link.fixed_latency_s
            + link.jitter_s
            + self.dt
        )
        """Under a MAC, the oldest a leader state can be when the next one arrives [s]: the
        cycles between two of a sender's transmissions that carry its state (two where a
        formation entry takes the state's place, ``swarm.wire.acoustic``), then a slot's air time
        and guard, the modem's latency and jitter, and the lockstep step that rounds the arrival
        up. None without a MAC."""
        self.leader_timeout_s = (
            self.spec.leader_timeout_s
            if self.age_bound_s is None
            else max(self.spec.leader_timeout_s, 2.0 * self.age_bound_s)
        )
        """The leader is given up after this long without a message [s]: ``leader_timeout_s``, or
        under a MAC at least two ages of information (one lost message is not yet a lost leader)."""
        self.horizon = self.spec.horizon
        model = model or VehicleModel()
        self._build = (model, sum(cbf_slots(self.spec)), cbf_slack_nonnegative, realtime)
        self._controller: InjectedSolverFailures | None = None
        self._safety_filter: SafetyFilter | None = None
        self._estimator: CurrentEstimator | None = None
        self.allocation = ThrusterAllocation()
        self.knowledge = Knowledge()
        # The surface briefing (``link.formation_briefing``): the first entries of the schedule
        # of this follower and of those it relays for, known before the dive.
        for briefed in () if self.is_head else (agent_id, *self.below):
            for entry in briefed_entries(mission, briefed, link.formation_briefing):
                self.knowledge.schedules.setdefault(briefed, FormationSchedule()).add(entry)
        if link.formation_briefing > 0:
            # ... and where every vehicle starts: on a slow link the first message of a vehicle
            # may come seconds in, and a vehicle's path may cross where another one waits.
            for other in mission.chain_order():
                if other != agent_id:
                    start = mission.vehicle(other)
                    state = (*start.initial_pose, *start.initial_velocity)
                    self.knowledge.briefed[other] = Broadcast(other, -1, 0.0, tuple(map(float, state)))
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        """(ξ_fb (12,), τ the thrusters produced [N, N·m; body] (6,)) of the last step."""
        self._last_plan: tuple[float, np.ndarray] | None = None
        """(time [s], planned positions [m; NED] (N+1, 3)) of the last controller step."""
        self.messages_ignored = 0
        self._range_floor: _RangeFloor | None = None
        self.briefing_ms = float("nan")
        """Wall time of the converged solve before the mission clock started (``brief``) [ms]."""

    def prepare(self) -> None:
        """Build the solver, the filter and the estimator (seconds of CasADi work). Done on first
        use otherwise; a process calls it before it announces itself ready."""
        if self._controller is not None:
            return
        model, n_slots, cbf_slack_nonnegative, realtime = self._build
        controller = make_controller(
            model, self.spec, self.dt, n_slots, cbf_slack_nonnegative, wall_time_caps=realtime
        )
        self._controller = InjectedSolverFailures(controller, self.solver_failure_windows)
        self._safety_filter = SafetyFilter(
            model,
            self.dt,
            n_slots,
            self.spec.force_limit_n,
            self.spec.torque_limit_nm,
            speed_limit_m_s=self.spec.linear_speed_limit_m_s,
        )
        self._estimator = CurrentEstimator(
            model, self.dt, self.mission.timing.plant_steps, enabled=self.mission.current.estimate
        )

    @property
    def prepared(self) -> bool:
        """Whether ``prepare`` has built the solver (a stopped start may leave a vehicle unbuilt)."""
        return self._controller is not None

    @property
    def controller(self) -> InjectedSolverFailures:
        self.prepare()
        return self._controller

    @property
    def safety_filter(self) -> SafetyFilter:
        self.prepare()
        return self._safety_filter

    @property
    def estimator(self) -> CurrentEstimator:
        self.prepare()
        return self._estimator

    @property
    def is_head(self) -> bool:
        return self.mission_leader is None

    @property
    def followed(self) -> str:
        """The ``leader`` column: the vehicle followed (or, holding detached, the nearest live
        one up the chain); "-" for the head or with no live vehicle above."""
        return self.leader_id or "-"

    # ---- the team ----------------------------------------------------------------------------
    def update_team(self, active: Collection[str], t: float, state: np.ndarray) -> None:
        """Take the set of vehicles still alive. A follower whose leader is lost re-attaches to the
        nearest live vehicle up the chain, with the lost ones' formation vectors composed into its
        own, if it hears that vehicle within d_c; otherwise it holds position (``detached``) and
        tries again at the next step. ``state`` is its own ξ (12,) at mission time ``t`` [s]."""
        if self.is_head or not active or (self.leader_id in active and not self.detached):
            return
        candidate, chain = nearest_live_above(self.mission, self.id, active)
        heard = self.knowledge.heard.get(candidate) if candidate is not None else None
        if in_reach(heard, t, state[:3], self.leader_timeout_s, self.mission.communication_range_m):
            self.leader_id, self.offset_chain, self.detached = candidate, tuple(chain), False
            self.knowledge.follow(heard)
            self.knowledge.default_offset = None
            event = {"t": t, "agent": self.id, "event": "reattached", "leader": candidate, "lost": chain[:-1]}
        else:
            if self.detached and self.leader_id == candidate:
                return  # still no one to follow; reported when it began
            self.leader_id, self.detached = candidate, True
            why = "no live vehicle up the chain" if candidate is None else f"{candidate} not heard within d_c"
            event = {
                "t": t,
                "agent": self.id,
                "event": "holding",
                "leader": candidate,
                "lost": chain[:-1],
                "reason": why,
            }
        self.reconfigurations.append(event)

    # ---- communication ---------------------------------------------------------------------
    def transmits_at(self, step: int) -> bool:
        """Whether the agent transmits at control step ``step``: under a MAC, when one of its slots
        starts within the step; otherwise every ``broadcast_period_s`` (or every step)."""
        if self.mac is not None:
            return self.mac.starts_within(self.id, step * self.dt, self.dt)
        period = self.spec.broadcast_period_s
        if period is None:
            return True
        return step % max(1, round(period / self.dt)) == 0

    def transmit(self, step: int, t: float, state: np.ndarray) -> Broadcast:
        """The acoustic broadcast at step k: own state ξ (12,) and the formation vectors for those
        below (and, with ``leader_prediction: plan``, the predicted path of the last plan).

        Sent before this step's deliveries are read, so a relayed vector is one hop older at
        each level of the chain, as on a real relay."""
        plan, plan_dt = b"", 0.0
        if self.spec.leader_prediction == "plan" and self._last_plan is not None:
            plan_t, positions = self._last_plan
            stride = max(1, self.horizon // (self.spec.plan_points - 1))
            # Re-based to now: the plan made at plan_t, from its point nearest t onwards.
            start = min(len(positions) - 1, max(0, round((t - plan_t) / self.dt)))
            points = positions[start::stride][: self.spec.plan_points]
            if len(points) >= 2:
                plan, plan_dt = pack_plan(points, np.asarray(state[:3])), stride * self.dt
        relayed, upcoming = self.knowledge.relayed(
            self.is_head, self.below, t, step=step, ahead=self.formation_ahead, dt=self.dt
        )
        return Broadcast(self.id, step, t, tuple(float(v) for v in state), relayed, plan, plan_dt, upcoming)

    def receive(self, messages: Iterable[Message]) -> None:
        """Take what the link delivered. Stale or out-of-order messages are ignored; formation
        information is taken from the leader only; every vehicle heard is kept for avoidance."""
        for msg in messages:
            if msg.sender != self.id and not self.knowledge.take(msg, self.is_head, self.leader_id):
                self.messages_ignored += 1

    # ---- before the mission clock ------------------------------------------------------------
    def brief(self, state: np.ndarray, obstacles: list[SensedObstacle]) -> None:
        """Before the mission clock starts: the controller's first, converged solve, of the problem
        the first step will pose (``state`` ξ (12,), ``obstacles`` as sensed at t = 0). The head
        is told its reference before launch (its mission file); what it learns this way is
        forgotten again, since in the mission it knows only what it receives. A follower has
        heard no leader before the clock starts, so it holds its pose: briefed on its leader's
        starting pose instead, its first real-time iterations would begin from a plan that
        follows a leader it has not heard yet."""
        briefing = Knowledge(briefed=dict(self.knowledge.briefed))
        if self.is_head:
            briefing.command = Command(
                "briefing", 0, 0.0, tuple(self.mission.reference), tuple(self.mission.formation)
            )
        told, self.knowledge = self.knowledge, briefing
        try:
            xi_fb, current = np.asarray(state, dtype=float), self.estimator.estimate_ned.copy()
            target, leader_positions, mode, _ = self._commands(0.0, xi_fb)
            spheres = self._sensors(0.0, xi_fb, obstacles)
            parameters = self._assemble(0.0, xi_fb, current, target, leader_positions, mode, spheres)
            started = time.perf_counter()
            self.controller.prepare(parameters)
            self.briefing_ms = (time.perf_counter() - started) * 1e3
        finally:
            self.knowledge = told

    # ---- the step: Algorithm 1, one pass -----------------------------------------------------
    def act(self, step: int, t: float, state: np.ndarray, obstacles: list[SensedObstacle]) -> Decision:
        """Algorithm 1, one pass, at control step ``step``, mission time ``t`` [s]. ``state`` is
        ξ_fb (12,): position [m; NED], Euler angles [rad], velocities [m/s, rad/s; body];
        ``obstacles`` what the sensors report now, nearest first (``sense_obstacles``).

        measure → commands → sensors → assemble → solve → guard → apply → shift; each block
        below names its step of the algorithm. The messages the step uses (command, leader and
        heard vehicles) were taken by ``receive`` before it."""
        # measure: ξ_fb ← StateFeedback(); the current estimate updated with it.
        xi_fb, current = self._measure(state)

        # commands: ξ_r (head) or ξ_L, A_i (follower) ← Commands(), as the tracking target.
        target, leader_positions, mode, leader_age = self._commands(t, xi_fb)

        # sensors: φ_ob,i, obstacles sensed and vehicles heard, as CBF spheres.
        spheres = self._sensors(t, xi_fb, obstacles)

        # assemble: P_i, the OCP's parameters.
        parameters = self._assemble(t, xi_fb, current, target, leader_positions, mode, spheres)

        # solve: τ*_iN ← NMPC(P_i, Ξ^m), τ*(k) its first input (the fallback plan if it failed).
        # (a mission's solver-fail windows wrap the controller: InjectedSolverFailures)
        plan = self.controller.make_step(parameters, initial=step == 0, t=t)

        # guard: τ ← SafetyFilter(τ*(k)); never a non-finite input.
        tau, filter_active = self._guard(xi_fb, plan.tau, current, spheres)

        # apply: ApplyInput(τ), what the thrusters will produce remembered for the next estimate.
        self._apply(xi_fb, tau)

        # shift: the controller shifted its own warm start; keep the plan for the broadcasts.
        self._shift(t, plan)

        return Decision(
            tau=tau,
            target=target[0].copy(),
            mode=mode,
            step=plan,
            filter_active=filter_active,
            current_estimate_ned=current.copy(),
            leader_message_age_s=leader_age,
            leader=self.followed,
        )

    def _measure(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ξ_fb (12,) as floats, and the water velocity estimate [m/s; NED] (3,) after the
        estimator has compared ξ_fb with its prediction from the last step's ξ_fb and input."""
        xi_fb = np.array(state, dtype=float)
        # The plant integrates the Euler angles as they come: a vehicle that rolled over and
        # back reads φ ≈ −2π. Upright is upright; unwrapped, every plan would look implausible
        # (|φ| > 1.4 rad) and the vehicle would fall back for good. Yaw stays continuous: its
        # targets are unwrapped to it.
        attitude = xi_fb[3:5]
        xi_fb[3:5] = np.where(np.abs(attitude) > np.pi, wrap_angle(attitude), attitude)
        if self._previous is not None:
            previous_state, applied_tau = self._previous
            self.estimator.update(previous_state, applied_tau, xi_fb)
        return xi_fb, self.estimator.estimate_ned.copy()

    def _commands(self, t: float, xi_fb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, str, float]:
        """Commands(): the target along the horizon (N+1, 12); the leader's predicted positions
        [m; NED] (N+1, 3) for the range constraint, or None (the head, or holding); the mode
        (``track``, or ``hold`` with no command, no usable leader message or detached); the age
        of the leader message used [s] (NaN for the head or when none was heard)."""
        times = t + self.dt * np.arange(self.horizon + 1)
        spec = self.spec
        if self.is_head:
            command = self.knowledge.command
            if command is None:
                return self._hold_target(xi_fb), None, "hold", float("nan")
            self.knowledge.hold_pose = None
            target = reference_target(command, times, xi_fb[5], spec)
            return self._governed(target, xi_fb), None, "track", float("nan")

        leader_msg = self.knowledge.leader
        age = float("nan") if leader_msg is None else t - leader_msg.t
        if leader_msg is None or self.detached or age > self.leader_timeout_s:
            return self._hold_target(xi_fb), None, "hold", age
        entry = composed_entry(self.knowledge, self.offset_chain, t)
        if entry is None:
            entry = self._default_entry(leader_msg, xi_fb, t)
        self.knowledge.hold_pose = None
        target, leader_positions = leader_target(leader_msg, entry, times, xi_fb[5], self.spec)
        return self._governed(target, xi_fb), leader_positions, "track", age

    def _governed(self, target: np.ndarray, xi_fb: np.ndarray) -> np.ndarray:
        """``target`` (N+1, 12) through the reference governor (``target_reach_m``)."""
        spec = self.spec
        return governed_target(target, xi_fb[:3], spec.target_reach_m, spec.target_closing_speed_m_s, self.dt)

    def _default_entry(self, leader_msg: Broadcast, xi_fb: np.ndarray, t: float) -> FormationEntry:
        """The formation vector of a follower that hears its leader but has not yet heard a vector
        for itself (on a slow modem the first may take a relay hop or two, 10-30 s): the position
        offset [m; NED] it had from the leader when it first needed one, at the leader's attitude,
        with the offset's length clipped to d_c minus the range margins (so that keeping it keeps
        the link). Holding its pose instead would let the leader fly out of range."""
        kept = self.knowledge.default_offset
        if kept is None or kept[0] != leader_msg.sender:
            offset = xi_fb[:3] - np.asarray(leader_msg.state[:3])
            limit = max(
                0.0, self.mission.communication_range_m - self.spec.range_margin_m - self._age_margin_m()
            )
            length = float(np.linalg.norm(offset))
            if length > limit:
                offset = offset * (limit / length)
            kept = (leader_msg.sender, offset)
            self.knowledge.default_offset = kept
        return FormationEntry((*kept[1].tolist(), 0.0, 0.0, 0.0), (0.0,) * 6, t)

    def _hold_target(self, xi_fb: np.ndarray) -> np.ndarray:
        """The hold failsafe: the level pose the vehicle had when tracking stopped, (N+1, 12)."""
        if self.knowledge.hold_pose is None:
            self.knowledge.hold_pose = hold_pose_of(xi_fb)
        return hold_target(self.knowledge.hold_pose, xi_fb[5], self.horizon)

    def _sensors(self, t: float, xi_fb: np.ndarray, obstacles: list[SensedObstacle]) -> Spheres:
        """Sensors: the obstacles sensed now, then the vehicles heard, as the OCP's CBF spheres. A
        vehicle not heard for longer than the leader timeout is dropped, as a stale leader is."""
        heard = self.knowledge.vehicles()
        return cbf_spheres(self.spec, self.dt, t, xi_fb[:3], obstacles, heard, self.leader_timeout_s)

    def _assemble(
        self,
        t: float,
        xi_fb: np.ndarray,
        current: np.ndarray,
        target: np.ndarray,
        leader_positions: np.ndarray | None,
        mode: str,
        spheres: Spheres,
    ) -> OcpParameters:
        """P_i: ξ_fb (12,), the target (N+1, 12), the current [m/s; NED] (3,), the spheres, and
        the range constraint to the leader's predicted positions [m; NED] (N+1, 3) within d_c,
        switched on only while a follower tracks its leader."""
        return OcpParameters(
            state=xi_fb,
            target=target,
            current_ned=current,
            leader_positions=np.zeros((self.horizon + 1, 3))
            if leader_positions is None
            else leader_positions,
            range_active=1.0 if (leader_positions is not None and mode == "track") else 0.0,
            range_m=self._range_m(t, xi_fb, leader_positions),
            sphere_centres=spheres.centres,
            sphere_radii=spheres.radii,
            sphere_active=spheres.active,
        )

    def _range_m(self, t: float, xi_fb: np.ndarray, leader_positions: np.ndarray | None) -> float:
        """The range constraint's radius at mission time ``t`` [s] (the OCP keeps
        ``range_margin_m`` more off it) [m]: d_c less what the leader can move in the age of
        information (``_age_margin_m``), eased in where a leader message finds the follower
        farther out. A message that moves the predicted leader away by what it did in the age of
        information would otherwise ask the follower to close the gap within the horizon, which
        no input gives: the range slack, an exact penalty, then dominates the problem and the
        solver's plans are refused step after step. So the radius never lies below a floor that
        starts, at the first leader message, at the follower's distance to the predicted leader
        plus ``range_margin_m`` and what the leader covers in one horizon; that rises by what a
        new message moves the predicted leader away from the follower; and that otherwise
        shrinks at ``RANGE_CLOSING_SPEED_M_S`` (sooner if the follower closes faster) down to d_c
        less the age margin, but never more than that speed's one step below the follower's
        distance plus ``range_margin_m``: the floor asks the follower to close in at that speed,
        not to be where it could not be by the next step. (Shrinking on regardless, it fell
        3.4 m below a follower chasing a leader extrapolated 13 s ahead, and every plan was
        refused for seconds on end.) The radius never exceeds d_c, and a follower cannot creep
        outward on it: it rises only with the leader's news."""
        d_c = self.mission.communication_range_m
        wanted = d_c - self._age_margin_m()
        leader_msg = self.knowledge.leader
        if leader_positions is None or leader_msg is None or wanted >= d_c:
            self._range_floor = None
            return min(d_c, wanted)
        now = float(np.linalg.norm(xi_fb[:3] - leader_positions[0]))
        # Over the horizon the predicted leader may draw away at its speed while the follower is
        # still speeding up: the floor allows for that much more.
        leader_speed = float(np.linalg.norm(leader_msg.state[6:9]))
        reachable = now + self.spec.range_margin_m + leader_speed * self.horizon * self.dt
        key = (leader_msg.sender, leader_msg.step)
        kept = self._range_floor
        if kept is None:
            floor = reachable
        else:
            closing = RANGE_CLOSING_SPEED_M_S * (t - kept.t)
            floor = max(wanted, kept.floor - closing)
            if kept.message != key:
                floor += max(0.0, now - kept.distance)  # the news moved the leader away
            # No lower than one step's closing inside where the follower is (nor above the
            # kept floor: it rises with news only).
            floor = max(floor, min(kept.floor, now + self.spec.range_margin_m - closing))
            floor = min(floor, reachable)
        floor = min(d_c, max(wanted, floor))
        self._range_floor = _RangeFloor(key, floor, t, now)
        return floor

    def _age_margin_m(self) -> float:
        """Under a MAC, what the leader can move in the age of information [m]: its reported speed
        times ``age_bound_s``, kept off d_c on top of ``range_margin_m`` (which covers a step's
        prediction error and the codec's centimetres). 0 without a MAC or a leader message."""
        leader_msg = self.knowledge.leader
        if self.age_bound_s is None or leader_msg is None:
            return 0.0
        return float(np.linalg.norm(leader_msg.state[6:9])) * self.age_bound_s

    def _guard(
        self, xi_fb: np.ndarray, tau: np.ndarray, current: np.ndarray, spheres: Spheres
    ) -> tuple[np.ndarray, bool]:
        """The input to apply [N, N·m; body] (6,), and whether the safety filter changed it. The
        filter (when the mission enables it) gives the input closest to τ*(k), within the force
        and torque limits, that keeps every sphere's braking-aware barrier from decaying faster
        than allowed over the next step; whatever happened, a non-finite input becomes zero."""
        filter_active = False
        if self.spec.safety_filter:
            guarded = self.safety_filter.filter(
                xi_fb,
                tau,
                current,
                spheres.centres[:, 0, :],
                spheres.velocities,
                spheres.radii,
                spheres.active,
            )
            tau, filter_active = guarded.tau, guarded.active
        if not np.all(np.isfinite(tau)):
            tau = np.zeros(6)
        return tau, filter_active

    def _apply(self, xi_fb: np.ndarray, tau: np.ndarray) -> None:
        """ApplyInput: the driver applies τ to the plant, whose thrusters saturate it. The
        estimator's next update needs the force they produce, so it is kept with ξ_fb."""
        self._previous = (xi_fb.copy(), self.allocation.saturate(tau)[0])

    def _shift(self, t: float, plan: ControlStep) -> None:
        """Shift: the controller shifts its own solution one stage inside ``make_step`` (the
        next warm start); the agent keeps the planned positions [m; NED] (N+1, 3), which
        ``transmit`` re-bases and sends with ``leader_prediction: plan``."""
        self._last_plan = (t, plan.planned_states[:, :3].copy())

    def idle_decision(self, state: np.ndarray, status: str) -> Decision:
        """What a step the vehicle never computed looks like in the record: zero input, no plan."""
        horizon = self.horizon
        step = ControlStep(
            tau=np.zeros(6),
            planned_states=np.tile(state, (horizon + 1, 1)),
            planned_inputs=np.zeros((horizon, 6)),
            clf_slack=float("nan"),
            cbf_slack_min=float("nan"),
            status=status,
            solve_ms=0.0,
            iterations=0,
            fallback=True,
        )
        return Decision(
            np.zeros(6),
            np.asarray(state, dtype=float).copy(),
            "hold",
            step,
            False,
            np.zeros(3),
            float("nan"),
            self.followed,
        )
