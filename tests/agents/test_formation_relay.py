"""The formation schedule down the chain over a slow modem (agents.knowledge, agents.agent).

- Relayed ahead (``link.formation_ahead``): the paper's three vehicles, at rest within d_c,
  talk over the real channel, MAC and acoustic codec of the 64 bit/s M64 preset (a TDMA cycle of
  6 s, a relay hop of one to two cycles); the coordinator's commands go to the head. The
  formation vector each follower acts on, step by step, is the commanded schedule's at that
  step (to the codec's resolution): the 30-s switch happens at the step it is due at the end of
  the chain, two hops down. Relayed only as they apply (``formation_ahead: 0``) the same switch
  reaches AUV3 seconds late, and without the surface briefing the first vector does too.
- Before it has heard a formation vector for itself, a follower that hears its leader keeps the
  offset it had from the leader when it first heard it (clipped to d_c less the range margin),
  and moves with the leader; the first vector that arrives replaces it.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.agent import AuvAgent
from link_emulator.channel import AcousticChannel
from swarm import wire
from swarm.mission import Mission, formation_at, load_mission
from swarm.sim.commander import Commander
from swarm.wire.acoustic import PayloadCodec
from swarm.wire.keys import COORDINATOR_ID
from tests.support.repo import PAPER

SWITCH_STEP = 301
"""The first control step of the paper's second formation segment (it covers 30 < t ≤ 70)."""


def offsets_acted_on(mission: Mission, steps: int) -> dict[str, np.ndarray]:
    """Per follower, the formation vector A (6,) its controller would act on at each step
    (NaN while it has none), the vehicles resting at their initial poses: (steps, 6)."""
    dt = mission.timing.control_dt_s
    order = mission.chain_order()
    agents = {a: AuvAgent(mission, a) for a in order}
    states = {a: np.concatenate([mission.vehicle(a).initial_pose, np.zeros(6)]) for a in order}
    channel = AcousticChannel.for_mission(mission)
    codec = PayloadCodec(mission)
    commander = Commander(mission)
    acted = {a: np.full((steps, 6), np.nan) for a in order[1:]}
    for k in range(steps):
        t = k * dt
        sent = {
            a: codec.encode(agents[a].transmit(k, t, states[a])) for a in order if agents[a].transmits_at(k)
        }
        channel.transmit(t, sent, {a: states[a][:3] for a in order})
        inbox = channel.due(t)
        command = commander.command(k, t)
        for a in order:
            messages: list[wire.Message] = [] if a != mission.head or command is None else [command]
            for sender, payload in inbox[a]:
                if sender == COORDINATOR_ID:
                    continue
                decoded = codec.decode(a, sender, payload, k)
                if decoded is not None:
                    messages.append(decoded)
            agents[a].receive(messages)
        for a in order[1:]:
            entry = agents[a].knowledge.entry_at(a, t)
            if entry is not None:
                acted[a][k] = entry.value(t)
    return acted


def commanded(mission: Mission, agent_id: str, steps: int) -> np.ndarray:
    dt = mission.timing.control_dt_s
    return np.array([formation_at(list(mission.formation), agent_id, k * dt)[0] for k in range(steps)])


def late_steps(mission: Mission, acted: np.ndarray, agent_id: str) -> np.ndarray:
    """The steps at which ``acted`` is not the commanded vector (to within 2 cm / 0.02 rad)."""
    want = commanded(mission, agent_id, len(acted))
    error = np.abs(acted - want)
    error[:, 5] = np.abs((acted[:, 5] - want[:, 5] + np.pi) % (2 * np.pi) - np.pi)
    return np.flatnonzero(~(np.nan_to_num(error, nan=np.inf) <= 0.02).all(axis=1))


def test_a_switch_relayed_ahead_is_applied_on_time_at_the_end_of_the_chain() -> None:
    mission = load_mission(PAPER, ["link.preset=m64", "duration_s=40"])
    assert mission.link.resolve().formation_ahead == 2
    acted = offsets_acted_on(mission, 340)
    for agent_id in ("auv2", "auv3"):
        assert late_steps(mission, acted[agent_id], agent_id).size == 0, agent_id
    # The switch itself is in the window, two hops down: the vector changes at its step.
    np.testing.assert_allclose(acted["auv3"][SWITCH_STEP - 1, :3], [0.0, -2.0, 0.0], atol=0.02)
    np.testing.assert_allclose(acted["auv3"][SWITCH_STEP, :3], [-5.0, 0.0, 0.0], atol=0.02)


def test_relayed_only_as_it_applies_the_switch_reaches_the_chains_end_late() -> None:
    mission = load_mission(PAPER, ["link.preset=m64", "link.formation_ahead=0", "duration_s=40"])
    acted = offsets_acted_on(mission, 400)
    late = late_steps(mission, acted["auv3"], "auv3")
    assert late.size > 0 and late.min() == SWITCH_STEP
    # A relay hop is one or two TDMA cycles (6.04 s each): at least a hop late at auv3.
    assert late.max() - SWITCH_STEP >= 60


def test_without_the_briefing_the_first_vector_comes_down_the_chain() -> None:
    mission = load_mission(PAPER, ["link.preset=m64", "link.formation_briefing=0", "duration_s=40"])
    acted = offsets_acted_on(mission, 340)
    late = late_steps(mission, acted["auv3"], "auv3")
    # Every first copy takes a 16-B slot of its own on the M64, every second transmission: the
    # head's four entries (two vectors now, two ahead) take four of its 6-s cycles, and AUV3's
    # first vector arrives some 20 s into the mission. Hence the briefing under the presets.
    assert late.min() == 0
    first_on_time = np.flatnonzero(~np.isin(np.arange(200), late))
    assert first_on_time.size == 0 or first_on_time.min() >= 150


# ---- the default offset before a formation vector ---------------------------------------------
def leader_message(
    step: int, t: float, position: list[float], formation: dict | None = None
) -> wire.Broadcast:
    state = np.zeros(12)
    state[:3] = position
    state[6] = 0.5  # surge [m/s; body]: the leader is under way along north
    return wire.Broadcast("auv1", step, t, tuple(state), formation or {})


def own_state(position: list[float]) -> np.ndarray:
    state = np.zeros(12)
    state[:3] = position
    return state


@pytest.mark.parametrize("prediction", ["hold", "extrapolate"])
def test_a_follower_without_its_vector_keeps_its_offset_from_the_leader(prediction: str) -> None:
    mission = load_mission(
        PAPER, [f"controller.leader_prediction={prediction}", "controller.target_reach_m=100"]
    )
    assert mission.link.resolve().formation_briefing == 0
    agent = AuvAgent(mission, "auv2")
    assert agent._commands(0.0, own_state([0.0, 0.0, 0.0]))[2] == "hold"  # no leader heard
    agent.receive([leader_message(1, 0.1, [-3.0, -3.0, -3.0])])
    me = own_state([0.0, 0.0, 0.0])
    target, leader_positions, mode, _ = agent._commands(0.1, me)
    assert mode == "track" and leader_positions is not None
    # The offset at first hearing: (3, 3, 3) from the leader, kept as the leader moves on.
    np.testing.assert_allclose(target[0, :3], [0.0, 0.0, 0.0], atol=1e-9)
    agent.receive([leader_message(50, 5.0, [-1.0, -3.0, -3.0])])
    target, _, mode, _ = agent._commands(5.0, own_state([0.5, 0.5, 0.5]))
    assert mode == "track"
    np.testing.assert_allclose(target[0, :3], [2.0, 0.0, 0.0], atol=1e-9)
    # The first vector heard replaces it.
    vector = wire.FormationEntry((0.0, 1.0, 4.0, 0.0, 0.0, 0.0), (0.0,) * 6, 5.1)
    agent.receive([leader_message(51, 5.1, [-1.0, -3.0, -3.0], {"auv2": vector})])
    target, _, _, _ = agent._commands(5.1, own_state([0.5, 0.5, 0.5]))
    # (the message is of this instant: at stage 0 there is nothing to extrapolate)
    np.testing.assert_allclose(target[0, :3], [-1.0, -2.0, 1.0], atol=1e-9)


def test_the_kept_offset_is_clipped_to_d_c_less_the_range_margin() -> None:
    mission = load_mission(PAPER, ["controller.leader_prediction=hold", "controller.target_reach_m=100"])
    agent = AuvAgent(mission, "auv2")
    agent.receive([leader_message(1, 0.1, [-19.9, 0.0, 0.0])])
    target, _, mode, _ = agent._commands(0.1, own_state([0.0, 0.0, 0.0]))
    limit = mission.communication_range_m - mission.controller.range_margin_m
    assert mode == "track"
    np.testing.assert_allclose(target[0, :3], [-19.9 + limit, 0.0, 0.0], atol=1e-9)


# ---- the range radius under a MAC ---------------------------------------------------------------
def test_the_range_floor_does_not_shrink_from_under_a_follower_that_cannot_close() -> None:
    """On the FSK preset a leader at 1.1 m/s makes the age margin 14 m (d_c − 14 m = 5.7 m). A
    follower that stays 9 m behind the extrapolated leader for 12 s is asked to close in by one
    step's 5 cm at most: the radius never falls below 9 m + range_margin_m − 5 cm (shrinking at
    0.5 m/s regardless, it would reach 5.7 m and ask for a 3 m jump). One that closes in at
    0.5 m/s has the radius follow it down."""
    mission = load_mission(PAPER, ["link.preset=micromodem_fsk", "controller.leader_prediction=extrapolate"])
    agent = AuvAgent(mission, "auv2")
    message = wire.Broadcast("auv1", 1, 0.1, (0.0,) * 6 + (1.1,) + (0.0,) * 5)
    agent.receive([message])
    margin = mission.controller.range_margin_m
    assert mission.communication_range_m - agent._age_margin_m() < 6.0
    for gap_rate, label in ((0.0, "holding 9 m"), (0.5, "closing at 0.5 m/s")):
        agent._range_floor = None
        radii, gaps = [], []
        for k in range(120):
            t = 0.2 + 0.1 * k
            gap = 9.0 - gap_rate * 0.1 * k
            _, leader_positions, mode, _ = agent._commands(t, own_state([0.0, 0.0, 0.0]))
            assert mode == "track" and leader_positions is not None
            me = own_state((leader_positions[0] - [gap, 0.0, 0.0]).tolist())
            radii.append(agent._range_m(t, me, leader_positions))
            gaps.append(gap)
        radii_arr, gaps_arr = np.array(radii), np.array(gaps)
        assert np.all(radii_arr >= gaps_arr + margin - 0.05 - 1e-9), label
        assert radii_arr[-1] <= gaps_arr[-1] + margin + 1.1 * 2.0 + 1e-9, label  # it follows down
