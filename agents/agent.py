"""One AUV's per-step logic, pure and transport-free (shared by ``swarm simulate`` and ``swarm agent``).

Owns what the agent knows (the command it got, the last message from its leader, the last
message heard from every other vehicle), the formation relay down the chain (paper Fig. 2b),
the tracking target it derives from that knowledge, the hold failsafe, and the step itself:

    ξ_fb ← StateFeedback();  ξ_r / ξ_L, A_i ← Commands();  φ_ob ← Sensors
    P ← (ξ_fb, ξ_r / ξ_L, A_i, φ_ob);  τ* ← NMPC(P);  τ ← SafetyFilter(τ*)

(paper Algorithm 1). The driver integrates the plant with τ and moves messages between agents.
An agent never reads another agent's truth state: only messages.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field

import numpy as np

from agents.control.controller import ControlStep
from agents.control.estimator import CurrentEstimator
from agents.control.factory import make_controller
from agents.control.injection import InjectedSolverFailures
from agents.control.ocp import OcpParameters
from agents.control.safety_filter import SafetyFilter
from agents.vehicle.model import N_STATE, VehicleModel, body_to_ned, body_to_ned_all, wrap_angle
from agents.vehicle.thrusters import ThrusterAllocation
from swarm.mission import ControllerSpec, Mission, formation_at, reference_along
from swarm.wire import Broadcast, Command, FormationEntry, Message, pack_plan


@dataclass(frozen=True)
class SensedObstacle:
    """An obstacle as the vehicle's sonar reports it at the current time."""

    position: np.ndarray
    """Centre [m; NED world], (3,)."""
    velocity: np.ndarray
    """[m/s; NED world], (3,)."""
    radius: float
    """r_ob [m]."""


def sense_obstacles(
    obstacles: Iterable[SensedObstacle], own_position: np.ndarray, sensing_range_m: float
) -> list[SensedObstacle]:
    """Obstacles whose surface lies within the sensing range, nearest first."""
    seen = []
    for ob in obstacles:
        gap = float(np.linalg.norm(ob.position - own_position)) - ob.radius
        if gap <= sensing_range_m:
            seen.append((gap, ob))
    return [ob for _, ob in sorted(seen, key=lambda item: item[0])]


def _follow_plan(msg: Broadcast, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions [m; NED] and velocities [m/s; NED] at ``times`` along a transmitted plan,
    linear between its points and continued at its last segment's velocity beyond its end."""
    points = msg.plan_positions()
    plan_times = msg.t + msg.plan_dt * np.arange(len(points))
    segment_velocity = np.diff(points, axis=0) / msg.plan_dt
    index = np.clip(np.searchsorted(plan_times, times, side="right") - 1, 0, len(points) - 2)
    positions = points[index] + segment_velocity[index] * (times - plan_times[index])[:, None]
    return positions, segment_velocity[index]


@dataclass
class Decision:
    """What the agent decided at one step, with the telemetry the recorder keeps."""

    tau: np.ndarray
    """Input to apply, after the safety filter [N, N·m; body], (6,)."""
    target: np.ndarray
    """Tracking target at stage 0, (12,)."""
    mode: str
    """``track`` or ``hold``."""
    step: ControlStep
    """The controller's step: its plan, slacks, status and solve time."""
    filter_active: bool
    current_estimate_ned: np.ndarray
    """Estimated water velocity [m/s; NED], (3,)."""
    leader_message_age_s: float
    """Age of the leader message used [s]; NaN for the head or when none was heard."""
    leader: str = "-"
    """The vehicle followed ("-" for the head, or the nearest live one while holding detached)."""


@dataclass
class Knowledge:
    command: Command | None = None
    leader: Broadcast | None = None
    heard: dict[str, Broadcast] = field(default_factory=dict)
    hold_pose: np.ndarray | None = None
    """Pose [m; NED, rad] held while the leader is unknown or lost."""


def cbf_slots(spec: ControllerSpec) -> tuple[int, int]:
    """CBF sphere slots of the OCP: (sensed obstacles, heard vehicles)."""
    return spec.max_obstacles, spec.max_heard_vehicles if spec.avoid_vehicles else 0


class AuvAgent:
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
        self.horizon = self.spec.horizon
        model = model or VehicleModel()
        self.n_obstacle_slots, self.n_vehicle_slots = cbf_slots(self.spec)
        n_slots = self.n_obstacle_slots + self.n_vehicle_slots
        self._build = (model, n_slots, cbf_slack_nonnegative, realtime)
        self._controller: InjectedSolverFailures | None = None
        self._safety_filter: SafetyFilter | None = None
        self._estimator: CurrentEstimator | None = None
        self.allocation = ThrusterAllocation()
        self.knowledge = Knowledge()
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self._last_plan: tuple[float, np.ndarray] | None = None
        """(time [s], planned positions [m; NED] (N+1, 3)) of the last controller step."""
        self.messages_ignored = 0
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
            model, self.dt, n_slots, self.spec.force_limit_n, self.spec.torque_limit_nm
        )
        self._estimator = CurrentEstimator(model, self.dt, enabled=self.mission.current.estimate)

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
        tries again at the next step."""
        if self.is_head or not active or (self.leader_id in active and not self.detached):
            return
        chain = [self.id]
        candidate = self.mission_leader
        while candidate is not None and candidate not in active:
            chain.insert(0, candidate)
            candidate = self.mission.vehicle(candidate).leader
        heard = self.knowledge.heard.get(candidate) if candidate is not None else None
        reachable = (
            heard is not None
            and t - heard.t <= self.spec.leader_timeout_s
            and float(np.linalg.norm(np.asarray(heard.state[:3]) - state[:3]))
            <= self.mission.communication_range_m
        )
        if reachable:
            self.leader_id, self.offset_chain, self.detached = candidate, tuple(chain), False
            self.knowledge.leader = heard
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

    def _formation_entry(self, leader_msg: Broadcast) -> FormationEntry | None:
        """This agent's offset from its leader as the leader relays it, composed along
        ``offset_chain``; None if the leader does not relay every part."""
        entries = [leader_msg.formation.get(agent_id) for agent_id in self.offset_chain]
        if any(entry is None for entry in entries):
            return None
        if len(entries) == 1:
            return entries[0]
        t_eval = leader_msg.t
        a = np.sum([entry.value(t_eval) for entry in entries], axis=0)
        rate = np.sum([entry.rate for entry in entries], axis=0)
        return FormationEntry(tuple(a.tolist()), tuple(rate.tolist()), t_eval)

    # ---- communication ---------------------------------------------------------------------
    def transmits_at(self, step: int) -> bool:
        period = self.spec.broadcast_period_s
        if period is None:
            return True
        return step % max(1, round(period / self.dt)) == 0

    def transmit(self, step: int, t: float, state: np.ndarray) -> Broadcast:
        """The acoustic broadcast at step k: own state and the formation vectors for those below
        (and, with ``leader_prediction: plan``, the predicted path of the last plan).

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
        return Broadcast(
            self.id, step, t, tuple(float(v) for v in state), self._relayed_formation(t), plan, plan_dt
        )

    def _relayed_formation(self, t: float) -> dict[str, FormationEntry]:
        if self.is_head:
            command = self.knowledge.command
            if command is None:
                return {}
            relayed = {}
            for agent_id in self.below:
                a, rate, _ = formation_at(list(command.formation), agent_id, t)
                relayed[agent_id] = FormationEntry(tuple(a.tolist()), tuple(rate.tolist()), t)
            return relayed
        leader_msg = self.knowledge.leader
        if leader_msg is None:
            return {}
        return {k: v for k, v in leader_msg.formation.items() if k in self.below}

    def receive(self, messages: Iterable[Message]) -> None:
        """Take what the link delivered. Stale or out-of-order messages are ignored; formation
        information is taken from the leader only; every vehicle heard is kept for avoidance."""
        for msg in messages:
            if msg.sender == self.id:
                continue
            if isinstance(msg, Command):
                if self.is_head and (
                    self.knowledge.command is None or msg.step >= self.knowledge.command.step
                ):
                    self.knowledge.command = msg
                else:
                    self.messages_ignored += 1
                continue
            last = self.knowledge.heard.get(msg.sender)
            if last is not None and msg.step <= last.step:
                self.messages_ignored += 1
                continue
            self.knowledge.heard[msg.sender] = msg
            if msg.sender == self.leader_id:
                self.knowledge.leader = msg

    # ---- the step ----------------------------------------------------------------------------
    def brief(self, state: np.ndarray, obstacles: list[SensedObstacle]) -> None:
        """Before the mission clock starts: the controller's first, converged solve, of the problem
        the first step will pose. The head is told its reference before launch (its mission file);
        what it learns this way is forgotten again, since in the mission it knows only what it
        receives. A follower has heard no leader before the clock starts, so it holds its pose.
        (Until 2026-12-18 a follower was briefed on its leader's starting pose and formation
        vector: the fast path's real-time iterations then began from a plan that followed a
        leader not yet heard, and a follower out of range drifted 0.5 m before it held.)"""
        briefing = Knowledge()
        if self.is_head:
            briefing.command = Command(
                "briefing", 0, 0.0, tuple(self.mission.reference), tuple(self.mission.formation)
            )
        told, self.knowledge = self.knowledge, briefing
        try:
            xi_fb = np.asarray(state, dtype=float)
            parameters, *_ = self._ocp_parameters(0.0, xi_fb, obstacles, self.estimator.estimate_ned.copy())
            started = time.perf_counter()
            self.controller.prepare(parameters)
            self.briefing_ms = (time.perf_counter() - started) * 1e3
        finally:
            self.knowledge = told

    def _ocp_parameters(
        self, t: float, xi_fb: np.ndarray, obstacles: list[SensedObstacle], current: np.ndarray
    ) -> tuple[OcpParameters, np.ndarray, str, float, AuvAgent._Spheres]:
        """Algorithm 1's Commands() and the sensed world, as the OCP's parameters; also the
        target, the mode, the leader message's age and the CBF spheres."""
        target, leader_positions, mode, leader_age = self._commands(t, xi_fb)
        spheres = self._spheres(t, xi_fb, obstacles)
        parameters = OcpParameters(
            state=xi_fb,
            target=target,
            current_ned=current,
            leader_positions=np.zeros((self.horizon + 1, 3))
            if leader_positions is None
            else leader_positions,
            range_active=1.0 if (leader_positions is not None and mode == "track") else 0.0,
            range_m=self.mission.communication_range_m,
            sphere_centres=spheres.centres,
            sphere_radii=spheres.radii,
            sphere_active=spheres.active,
        )
        return parameters, target, mode, leader_age, spheres

    def act(self, step: int, t: float, state: np.ndarray, obstacles: list[SensedObstacle]) -> Decision:
        """Algorithm 1, one pass. ``state`` is ξ_fb; ``obstacles`` what the sensors report now."""
        xi_fb = np.asarray(state, dtype=float)
        current = self._estimate_current(xi_fb)
        parameters, target, mode, leader_age, spheres = self._ocp_parameters(t, xi_fb, obstacles, current)
        plan = self.controller.make_step(parameters, initial=step == 0, t=t)
        tau = plan.tau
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
        self._previous = (xi_fb.copy(), self.allocation.saturate(tau)[0])
        self._last_plan = (t, plan.planned_states[:, :3].copy())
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

    def _estimate_current(self, xi_fb: np.ndarray) -> np.ndarray:
        if self._previous is not None:
            previous_state, applied_tau = self._previous
            self.estimator.update(previous_state, applied_tau, xi_fb)
        return self.estimator.estimate_ned.copy()

    # ---- Commands(): what to track ----------------------------------------------------------
    def _commands(self, t: float, xi_fb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, str, float]:
        """Target along the horizon (N+1, 12), the leader's predicted positions (N+1, 3) or None,
        the mode, and the age of the leader message used [s] (NaN for the head)."""
        times = t + self.dt * np.arange(self.horizon + 1)
        if self.is_head:
            command = self.knowledge.command
            if command is None:
                return self._hold_target(xi_fb), None, "hold", float("nan")
            poses, rates, _ = reference_along(list(command.reference), times)
            target = self._pose_target(poses, rates, xi_fb)
            self.knowledge.hold_pose = None
            return target, None, "track", float("nan")

        leader_msg = self.knowledge.leader
        age = float("nan") if leader_msg is None else t - leader_msg.t
        entry = None if leader_msg is None or self.detached else self._formation_entry(leader_msg)
        if entry is None or age > self.spec.leader_timeout_s:
            return self._hold_target(xi_fb), None, "hold", age
        self.knowledge.hold_pose = None
        leader_state = np.asarray(leader_msg.state)
        if self.spec.leader_prediction == "hold":
            # The paper: ξ_L and A_i as received, frozen over the horizon.
            a = np.asarray(entry.value(leader_msg.t))
            row = leader_state.copy()
            row[:6] += a
            row[3:5] = np.clip(
                row[3:5], -self.spec.reference_attitude_limit_rad, self.spec.reference_attitude_limit_rad
            )
            target = np.tile(row, (self.horizon + 1, 1))
            target[:, 5] = self._unwrap_yaw(target[:, 5], xi_fb[5])
            leader_positions = np.tile(leader_state[:3], (self.horizon + 1, 1))
            return target, leader_positions, "track", age
        # Constant-velocity prediction of the leader from its message time, or its own plan.
        leader_velocity_ned = body_to_ned(leader_state[3:6]) @ leader_state[6:9]
        elapsed = times - leader_msg.t
        leader_positions = leader_state[:3] + np.outer(elapsed, leader_velocity_ned)
        velocities = np.tile(leader_velocity_ned, (self.horizon + 1, 1))
        if self.spec.leader_prediction == "plan" and leader_msg.plan:
            leader_positions, velocities = _follow_plan(leader_msg, times)
        leader_attitude = np.tile(leader_state[3:6], (self.horizon + 1, 1))
        leader_attitude[:, 2] += elapsed * leader_state[11]
        formation = entry.values(times)
        poses = np.hstack([leader_positions, leader_attitude]) + formation
        rates = np.hstack(
            [np.tile(leader_velocity_ned, (self.horizon + 1, 1)), np.zeros((self.horizon + 1, 3))]
        )
        rates[:, 5] = leader_state[11]
        rates += np.asarray(entry.rate)
        return self._pose_target(poses, rates, xi_fb), leader_positions, "track", age

    def _pose_target(self, poses: np.ndarray, rates: np.ndarray, xi_fb: np.ndarray) -> np.ndarray:
        """Full 12-state targets from poses [m; NED, rad] and their rates [m/s; NED, rad/s]:
        attitude clipped away from the Euler singularity, yaw unwrapped to the vehicle's, and
        the linear velocity expressed in the target's body frame."""
        limit = self.spec.reference_attitude_limit_rad
        target = np.zeros((len(poses), N_STATE))
        target[:, :6] = poses
        target[:, 3:5] = np.clip(target[:, 3:5], -limit, limit)
        target[:, 5] = self._unwrap_yaw(target[:, 5], xi_fb[5])
        # v_body = R(Θ)ᵀ·v_ned for every target, at once.
        target[:, 6:9] = np.einsum("mji,mj->mi", body_to_ned_all(target[:, 3:6]), rates[:, :3])
        target[:, 9:12] = rates[:, 3:6]
        return target

    @staticmethod
    def _unwrap_yaw(yaw: np.ndarray, vehicle_yaw: float) -> np.ndarray:
        """Yaw targets moved by whole turns so that the first lies within π of the vehicle's yaw
        and the rest follow on continuously: the tracking error is the wrapped yaw error."""
        yaw = np.unwrap(yaw)
        return yaw + (vehicle_yaw + wrap_angle(yaw[0] - vehicle_yaw) - yaw[0])

    def _hold_target(self, xi_fb: np.ndarray) -> np.ndarray:
        if self.knowledge.hold_pose is None:
            self.knowledge.hold_pose = np.concatenate([xi_fb[:3], [0.0, 0.0, xi_fb[5]]])
        row = np.zeros(N_STATE)
        row[:6] = self.knowledge.hold_pose
        row[5] = xi_fb[5] + wrap_angle(row[5] - xi_fb[5])
        return np.tile(row, (self.horizon + 1, 1))

    # ---- Sensors: obstacles and vehicles heard ----------------------------------------------
    @dataclass
    class _Spheres:
        centres: np.ndarray
        velocities: np.ndarray
        radii: np.ndarray
        active: np.ndarray

    def _spheres(self, t: float, xi_fb: np.ndarray, obstacles: list[SensedObstacle]) -> _Spheres:
        n_slots = self.n_obstacle_slots + self.n_vehicle_slots
        steps = self.dt * np.arange(self.horizon + 1)
        centres = np.zeros((n_slots, self.horizon + 1, 3))
        centres[:] = xi_fb[:3] + 1e3  # empty slots: far away and switched off
        velocities = np.zeros((n_slots, 3))
        radii = np.ones(n_slots)
        active = np.zeros(n_slots)
        r_rb = self.spec.safety_radius_m
        for slot, ob in enumerate(obstacles[: self.n_obstacle_slots]):
            centres[slot] = ob.position + np.outer(steps, ob.velocity)
            velocities[slot] = ob.velocity
            radii[slot] = r_rb + ob.radius
            active[slot] = 1.0
        heard = list(self.knowledge.heard.values())
        if self.n_vehicle_slots and heard:
            # Every vehicle heard, in one array expression: in a large team a vehicle hears
            # dozens. Each moves on at its last reported velocity for at most the prediction limit.
            limit = self.spec.vehicle_prediction_limit_s
            states = np.array([msg.state for msg in heard])
            velocities_ned = np.einsum("mij,mj->mi", body_to_ned_all(states[:, 3:6]), states[:, 6:9])
            ages = t - np.array([msg.t for msg in heard])
            elapsed = np.minimum(ages[:, None] + steps, limit)
            paths = states[:, None, :3] + elapsed[:, :, None] * velocities_ned[:, None, :]
            nearest = np.argsort(np.linalg.norm(paths[:, 0] - xi_fb[:3], axis=1), kind="stable")
            for i, m in enumerate(nearest[: self.n_vehicle_slots]):
                slot = self.n_obstacle_slots + i
                centres[slot] = paths[m]
                velocities[slot] = velocities_ned[m] if ages[m] < limit else 0.0
                radii[slot] = 2 * r_rb
                active[slot] = 1.0
        return self._Spheres(centres, velocities, radii, active)
