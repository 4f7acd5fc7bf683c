"""What one agent knows of the others: only what messages told it, never their true states.

The head keeps the coordinator's last command (reference ξ_r and formation schedule); every
agent keeps the last broadcast heard from each other vehicle (for avoidance) and, among them,
its leader's (ξ_L and the formation vectors it relays down the chain, paper Fig. 2b). Here also
the relay itself (what an agent passes on to those below it), the composition of formation
vectors past lost vehicles, and the search up the chain for a vehicle to re-attach to.
Transport-free and pure.

Formation vectors are kept as a small schedule per agent (``FormationSchedule``): entries by the
time they apply from, each in force until the next one starts, evaluated at the agent's own
clock. Relayed only as they apply (``link.formation_ahead: 0``), the schedule holds the vector
the leader's last message carried, as the paper's relay does. With ``formation_ahead: n`` the
head also relays each follower's next n segments ahead of their start, and every follower
forwards those it holds: a switch then happens on time at every level of the chain whenever the
relay's latency is below the lead.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field

import numpy as np

from swarm.mission import Mission, formation_at
from swarm.wire import Broadcast, Command, FormationEntry, Message
from swarm.wire.messages import FORMATION_LEAD_STEPS
from swarm.wire.schedule import schedule_breakpoints

SCHEDULE_FUTURE_ENTRIES = 8
"""Upcoming entries kept per agent (the nearest ones); a relay carries at most ``formation_ahead``."""


@dataclass
class FormationSchedule:
    """One agent's formation vectors as heard: entries sorted by the time they apply from
    (``FormationEntry.t_eval`` [s]); each is in force from its start until the next one's."""

    entries: list[FormationEntry] = field(default_factory=list)

    def add(self, entry: FormationEntry) -> None:
        """Keep ``entry``; one of the same start (to within a microsecond) is replaced by it."""
        kept = [e for e in self.entries if abs(e.t_eval - entry.t_eval) > 1e-6]
        kept.append(entry)
        kept.sort(key=lambda e: e.t_eval)
        self.entries = kept

    def prune(self, t: float) -> None:
        """Forget what no clock at or after ``t`` [s] can use: the entries before the one in force
        at t, and the farthest upcoming ones beyond ``SCHEDULE_FUTURE_ENTRIES``."""
        current = self.index_at(t)
        start = max(current, 0)
        self.entries = self.entries[start : max(current, 0) + 1 + SCHEDULE_FUTURE_ENTRIES]

    def index_at(self, t: float) -> int:
        """Index of the entry in force at ``t`` [s] (the latest that started by t); −1 if none."""
        index = -1
        for i, entry in enumerate(self.entries):
            if entry.t_eval <= t + 1e-9:
                index = i
            else:
                break
        return index

    def at(self, t: float) -> FormationEntry | None:
        """The entry in force at ``t`` [s]; None before any."""
        index = self.index_at(t)
        return None if index < 0 else self.entries[index]

    def upcoming(self, t: float, count: int) -> tuple[FormationEntry, ...]:
        """The next ``count`` entries starting after ``t`` [s]."""
        index = self.index_at(t)
        return tuple(self.entries[index + 1 : index + 1 + count])


@dataclass
class Knowledge:
    """What the agent has been told, message by message; the pose it holds meanwhile."""

    command: Command | None = None
    """The head's last command from the coordinator; None for a follower or before the first."""
    leader: Broadcast | None = None
    """The last broadcast of the leader followed now; None before the first."""
    heard: dict[str, Broadcast] = field(default_factory=dict)
    """The last broadcast of every other vehicle heard, by sender."""
    briefed: dict[str, Broadcast] = field(default_factory=dict)
    """The other vehicles' start states told at the surface briefing (``link.formation_briefing``
    > 0), by vehicle, as messages of t = 0: each one's CBF sphere until its first real message
    (never a leader message)."""
    hold_pose: np.ndarray | None = None
    """Pose [m; NED, rad] (6,) held while there is nothing to track; None while tracking."""
    schedules: dict[str, FormationSchedule] = field(default_factory=dict)
    """Per agent, the formation entries heard from the leader followed (a follower's own and
    those it relays down the chain)."""
    default_offset: tuple[str, np.ndarray] | None = None
    """(leader id, offset [m; NED] (3,)): the offset a follower keeps from its leader before it
    has heard a formation vector for itself; None until it first needs one."""

    def take(self, msg: Message, is_head: bool, leader_id: str | None) -> bool:
        """Keep one delivered message from another vehicle or the coordinator; False if it is
        ignored: a command to a follower, or a message older than (or as old as) the last one
        kept from its sender. A broadcast from ``leader_id`` becomes the leader message."""
        if isinstance(msg, Command):
            if is_head and (self.command is None or msg.step >= self.command.step):
                self.command = msg
                return True
            return False
        last = self.heard.get(msg.sender)
        if last is not None and msg.step <= last.step:
            return False
        self.heard[msg.sender] = msg
        if msg.sender == leader_id:
            self.follow(msg)
        return True

    def vehicles(self) -> list[Broadcast]:
        """The last message of every other vehicle, heard or else briefed."""
        return list({**self.briefed, **self.heard}.values())

    def follow(self, msg: Broadcast) -> None:
        """Make ``msg`` the leader message and keep the formation entries it carries (in force at
        its time, and those relayed ahead) in the schedules."""
        self.leader = msg
        for agent_id, entry in msg.formation.items():
            self._schedule(agent_id).add(entry)
        for agent_id, entries in msg.upcoming.items():
            for entry in entries:
                if entry.t_eval > msg.t:
                    self._schedule(agent_id).add(entry)
        for schedule in self.schedules.values():
            schedule.prune(msg.t)

    def _schedule(self, agent_id: str) -> FormationSchedule:
        return self.schedules.setdefault(agent_id, FormationSchedule())

    def entry_at(self, agent_id: str, t: float) -> FormationEntry | None:
        """``agent_id``'s formation entry in force at ``t`` [s], as heard; None if none yet."""
        schedule = self.schedules.get(agent_id)
        return None if schedule is None else schedule.at(t)

    def relayed(
        self, is_head: bool, below: Collection[str], t: float, *, step: int, ahead: int, dt: float
    ) -> tuple[dict[str, FormationEntry], dict[str, tuple[FormationEntry, ...]]]:
        """The formation vectors this agent passes on at control step ``step``, mission time ``t``
        [s], to the vehicles ``below`` it: those in force now, and per agent up to ``ahead``
        upcoming ones within ``FORMATION_LEAD_STEPS`` control steps of ``dt`` [s]. The head
        evaluates its command's schedule; a follower forwards what it holds from its leader (in
        force now: the leader's latest, one hop older)."""
        current: dict[str, FormationEntry] = {}
        upcoming: dict[str, tuple[FormationEntry, ...]] = {}
        if is_head:
            if self.command is None:
                return current, upcoming
            segments = list(self.command.formation)
            # Breakpoints up to the end of what the command covers, not the step after it: a
            # command clips its last segment at its horizon, where the schedule would seem to
            # hold its value (a change that is not the mission's).
            known_step = math.floor(max((s.end_s for s in segments), default=0.0) / dt + 1e-9)
            last_step = min(step + FORMATION_LEAD_STEPS, known_step)
            for agent_id in below:
                a, rate, _ = formation_at(segments, agent_id, t)
                current[agent_id] = FormationEntry(tuple(a.tolist()), tuple(rate.tolist()), t)
                if ahead > 0:
                    points = schedule_breakpoints(segments, agent_id, dt, step, last_step)
                    if points:
                        upcoming[agent_id] = tuple(entry for _, entry in points[:ahead])
            return current, upcoming
        for agent_id in below:
            entry = self.entry_at(agent_id, t)
            if entry is not None:
                current[agent_id] = entry
            if ahead > 0 and agent_id in self.schedules:
                future = tuple(
                    e
                    for e in self.schedules[agent_id].upcoming(t, ahead)
                    if e.t_eval <= t + FORMATION_LEAD_STEPS * dt
                )
                if future:
                    upcoming[agent_id] = future
        return current, upcoming


def composed_entry(knowledge: Knowledge, offset_chain: Iterable[str], t: float) -> FormationEntry | None:
    """An agent's offset A_i from its leader as heard, in force at ``t`` [s]: the sum of the
    vectors of every vehicle in ``offset_chain`` (offsets compose along the chain); None if one
    part has not been heard."""
    entries = [knowledge.entry_at(agent_id, t) for agent_id in offset_chain]
    if any(entry is None for entry in entries):
        return None
    if len(entries) == 1:
        return entries[0]
    a = np.sum([entry.value(t) for entry in entries], axis=0)
    rate = np.sum([entry.rate for entry in entries], axis=0)
    return FormationEntry(tuple(a.tolist()), tuple(rate.tolist()), t)


def nearest_live_above(
    mission: Mission, agent_id: str, active: Collection[str]
) -> tuple[str | None, list[str]]:
    """The nearest vehicle up the mission's chain from ``agent_id`` that is in ``active`` (None
    if there is none), and the ids whose formation vectors compose to ``agent_id``'s offset from
    it: the lost vehicles in between, top down, then ``agent_id`` itself."""
    chain = [agent_id]
    candidate = mission.vehicle(agent_id).leader
    while candidate is not None and candidate not in active:
        chain.insert(0, candidate)
        candidate = mission.vehicle(candidate).leader
    return candidate, chain


def in_reach(
    heard: Broadcast | None, t: float, position: np.ndarray, timeout_s: float, range_m: float
) -> bool:
    """Whether a vehicle last heard in ``heard`` can be followed from ``position`` [m; NED] (3,)
    at mission time ``t`` [s]: heard within ``timeout_s`` [s], from within ``range_m`` (d_c) [m]."""
    return (
        heard is not None
        and t - heard.t <= timeout_s
        and float(np.linalg.norm(np.asarray(heard.state[:3]) - position)) <= range_m
    )
