"""A follower's re-attachment up the chain (agents.agent.AuvAgent) when vehicles are lost: to the
nearest live vehicle with the composed formation offset, holding while that one is out of range,
holding when the head is lost."""

from __future__ import annotations

import numpy as np

from agents.agent import AuvAgent
from swarm import wire
from tests.support.missions import chain_mission


def broadcast_with_formation(sender: str, t: float, position: list[float], vectors: dict) -> wire.Broadcast:
    state = np.zeros(12)
    state[:3] = position
    formation = {k: wire.FormationEntry(tuple(v), (0.0,) * 6, t) for k, v in vectors.items()}
    return wire.Broadcast(sender, 10, t, tuple(state), formation)


def test_follower_reattaches_to_the_nearest_live_vehicle_with_composed_offset() -> None:
    mission = chain_mission([[0, 0, 2], [-3, 0, 2], [-6, 0, 2], [-9, 0, 2]])
    agent = AuvAgent(mission, "auv3")
    a2, a3 = [-3.0, 1.0, 0, 0, 0, 0], [-3.0, 2.0, 0, 0, 0, 0]
    head = broadcast_with_formation("auv1", 1.0, [10, 0, 2], {"auv2": a2, "auv3": a3, "auv4": a3})
    agent.receive([head])
    state = np.zeros(12)
    state[:3] = [4.0, 3.0, 2.0]
    agent.update_team({"auv1", "auv2", "auv3", "auv4"}, 1.0, state)
    assert agent.leader_id == "auv2" and not agent.reconfigurations
    agent.update_team({"auv1", "auv3", "auv4"}, 1.0, state)
    assert agent.leader_id == "auv1" and not agent.detached
    assert agent.offset_chain == ("auv2", "auv3")
    assert agent.reconfigurations[-1]["event"] == "reattached"
    target, leader_positions, mode, _ = agent._commands(1.0, state)
    assert mode == "track"
    np.testing.assert_allclose(target[0, :3], np.array([10, 0, 2]) + np.array(a2[:3]) + np.array(a3[:3]))
    np.testing.assert_allclose(leader_positions[0], [10, 0, 2])


def test_follower_holds_when_the_nearest_live_vehicle_is_out_of_range_then_joins() -> None:
    mission = chain_mission([[0, 0, 2], [-3, 0, 2], [-6, 0, 2]])
    agent = AuvAgent(mission, "auv3")
    state = np.zeros(12)
    state[:3] = [-6.0, 0.0, 2.0]
    far = broadcast_with_formation("auv1", 1.0, [30, 0, 2], {"auv2": [-3] + [0] * 5, "auv3": [-3] + [0] * 5})
    agent.receive([far])
    agent.update_team({"auv1", "auv3"}, 1.0, state)
    assert agent.detached and agent.reconfigurations[-1]["event"] == "holding"
    assert agent._commands(1.0, state)[2] == "hold"
    agent.update_team({"auv1", "auv3"}, 1.1, state)
    assert len(agent.reconfigurations) == 1, "a continuing hold is reported once"
    near = broadcast_with_formation("auv1", 2.0, [5, 0, 2], {"auv2": [-3] + [0] * 5, "auv3": [-3] + [0] * 5})
    near = wire.Broadcast(near.sender, 20, near.t, near.state, near.formation)
    agent.receive([near])
    agent.update_team({"auv1", "auv3"}, 2.0, state)
    assert not agent.detached and agent.leader_id == "auv1"
    assert agent._commands(2.0, state)[2] == "track"


def test_head_lost_leaves_its_follower_holding() -> None:
    mission = chain_mission([[0, 0, 2], [-3, 0, 2]])
    agent = AuvAgent(mission, "auv2")
    agent.update_team({"auv2"}, 3.0, np.zeros(12))
    assert agent.detached and agent.leader_id is None
    assert agent.reconfigurations[-1]["reason"] == "no live vehicle up the chain"
