"""What one agent knows of the others: only what messages told it, never their true states.

The head keeps the coordinator's last command (reference ξ_r and formation schedule); every
agent keeps the last broadcast heard from each other vehicle (for avoidance) and, among them,
its leader's (ξ_L and the formation vectors it relays down the chain, paper Fig. 2b). Here also
the relay itself (what an agent passes on to those below it), the composition of formation
vectors past lost vehicles, and the search up the chain for a vehicle to re-attach to.
Transport-free and pure.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from swarm.mission import Mission, formation_at
from swarm.wire import Broadcast, Command, FormationEntry, Message


@dataclass
class Knowledge:
    """What the agent has been told, message by message; the pose it holds meanwhile."""

    command: Command | None = None
    """The head's last command from the coordinator; None for a follower or before the first."""
    leader: Broadcast | None = None
    """The last broadcast of the leader followed now; None before the first."""
    heard: dict[str, Broadcast] = field(default_factory=dict)
    """The last broadcast of every other vehicle heard, by sender."""
    hold_pose: np.ndarray | None = None
    """Pose [m; NED, rad] (6,) held while there is nothing to track; None while tracking."""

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
            self.leader = msg
        return True

    def relayed(self, is_head: bool, below: Collection[str], t: float) -> dict[str, FormationEntry]:
        """The formation vectors this agent passes on at mission time ``t`` [s] to the vehicles
        ``below`` it: the head evaluates its command's schedule; a follower forwards what its
        leader relayed, one hop older."""
        if is_head:
            if self.command is None:
                return {}
            relayed = {}
            for agent_id in below:
                a, rate, _ = formation_at(list(self.command.formation), agent_id, t)
                relayed[agent_id] = FormationEntry(tuple(a.tolist()), tuple(rate.tolist()), t)
            return relayed
        if self.leader is None:
            return {}
        return {k: v for k, v in self.leader.formation.items() if k in below}


def composed_entry(leader_msg: Broadcast, offset_chain: tuple[str, ...]) -> FormationEntry | None:
    """An agent's offset A_i from its leader as ``leader_msg`` relays it: the sum of the vectors
    of every vehicle in ``offset_chain`` (offsets compose along the chain), evaluated at the
    message time; None if the leader does not relay every part."""
    entries = [leader_msg.formation.get(agent_id) for agent_id in offset_chain]
    if any(entry is None for entry in entries):
        return None
    if len(entries) == 1:
        return entries[0]
    t_eval = leader_msg.t
    a = np.sum([entry.value(t_eval) for entry in entries], axis=0)
    rate = np.sum([entry.rate for entry in entries], axis=0)
    return FormationEntry(tuple(a.tolist()), tuple(rate.tolist()), t_eval)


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
