"""The acoustic codec (swarm.wire.acoustic): quantized fields, message sizes, formation repetition.

- Fields: bits from minimum, maximum and resolution, by hand; values at the bounds round-trip
  exactly; values beyond them clamp to the bound and are counted; angles wrap.
- Round trip (hypothesis): any state within the mission's bounds decodes within half of each
  field's resolution; a plan's points within half the plan resolution, without accumulating.
- Sizes: the state message is at most 16 B; on each modem preset a transmission (state, every
  formation entry, a plan) never exceeds the preset's slot of frames.
- Formation entries: sent only when they change, in ``formation_repeats`` transmissions, held
  by the receiver and carried in every broadcast it decodes; a newer sequence number replaces.
- Formation schedules (hypothesis): an entry in force and entries relayed ahead of their start,
  each stamped with its start step, decode to the same schedule (starts exact, values within
  half a resolution), whatever the relay latency up to 112 steps; zero rates are sent as zero.
- Time stamps: the state's step modulo 1024 is recovered as the latest step not after the
  receiver's; a formation entry's start as the step nearest it (past or future).
- Refused frames: another sender's state, an unknown kind, truncation: None, counted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.mission import Mission, load_mission
from swarm.wire import Broadcast, FormationEntry, pack_plan
from swarm.wire.acoustic import (
    STATE_MAX_BYTES,
    STEP_PERIOD,
    AcousticCodec,
    PayloadCodec,
    _unwrap_near,
    _unwrap_step,
    layout_for,
)
from swarm.wire.fields import Quantity
from swarm.wire.messages import FORMATION_LEAD_STEPS
from tests.support.repo import PAPER

MODEM_PRESETS = ("m64", "micromodem_fsk", "micromodem_psk")


def paper(preset: str = "micromodem_psk", *overrides: str) -> Mission:
    return load_mission(PAPER, [f"link.preset={preset}", *overrides])


def state_at(mission: Mission) -> tuple[float, ...]:
    return (10.0, -3.0, 2.0, 0.05, -0.1, 1.0, 0.7, 0.01, -0.02, 0.0, 0.01, -0.05)


def test_field_bits_by_hand_and_bounds_round_trip_exactly() -> None:
    q = Quantity("u", -2.0, 2.0, 0.01)
    assert q.levels == 401 and q.bits == 9  # 2^8 = 256 < 401 ≤ 512
    assert Quantity("x", 0.0, 1.0, 1.0).bits == 1
    assert Quantity("x", 0.0, 255.0, 1.0).bits == 8 and Quantity("x", 0.0, 256.0, 1.0).bits == 9
    for value in (-2.0, 2.0, 0.0):
        code, clamped = q.code(value)
        assert not clamped and q.value(code) == pytest.approx(value, abs=1e-12)
    assert q.code(2.5) == (400, True) and q.code(-7.0) == (0, True)
    assert q.code(float("nan"))[1]
    yaw = Quantity("yaw", -math.pi, math.pi, 0.01, wrap=True)
    a, clamped = yaw.code(math.pi + 0.5)
    assert not clamped and yaw.value(a) == pytest.approx(-math.pi + 0.5, abs=0.005)


def test_state_message_is_16_bytes_and_the_layout_is_the_papers() -> None:
    layout = layout_for(paper())
    assert layout.state_bytes <= STATE_MAX_BYTES
    assert layout.state_bits <= 8 * STATE_MAX_BYTES
    assert layout.position_resolution_m == 0.01
    assert [q.name for q in layout.state] == [
        "x",
        "y",
        "z",
        "roll",
        "pitch",
        "yaw",
        "u",
        "v",
        "w",
        "p",
        "q",
        "r",
    ]


@pytest.mark.parametrize("preset", MODEM_PRESETS)
def test_every_transmission_fits_the_presets_slot(preset: str) -> None:
    # Not briefed: the paper's first entries are then relayed, as every later segment is.
    mission = paper(preset, "controller.leader_prediction=plan", "link.formation_briefing=0")
    link = mission.link.resolve()
    codec = AcousticCodec(mission, link)
    formation = {
        "auv2": FormationEntry((0.0, 1.0, 4.0, 0.0, 0.0, 0.0), (0.0,) * 6, 0.0),
        "auv3": FormationEntry((0.0, -2.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, 0.0),
    }
    state = state_at(mission)
    plan = pack_plan(np.array(state[:3]) + np.outer(np.arange(6), [0.28, 0.0, 0.0]), np.array(state[:3]))
    sizes = []
    for step in range(8):
        payload = codec.encode(Broadcast("auv1", step, step * 0.1, state, formation, plan, 0.4))
        sizes.append(len(payload))
        assert len(payload) <= link.transmission_bytes, (preset, step, len(payload))
    assert link.frame_bytes * link.slot_frames == link.transmission_bytes
    if preset == "micromodem_psk":
        assert sizes[0] == 16 + 2 * codec.layout.formation_bytes + codec.layout.plan_bytes(4, 6)
    if preset == "m64":
        # Two 8-B packets: the state, and every second time an entry's first copy in its place;
        # the repeats do not take the state's place.
        entry = codec.layout.formation_bytes
        assert sizes == [16, entry, 16, entry, 16, 16, 16, 16]
        assert codec.counters.state_replaced == 2


def _states(mission: Mission) -> st.SearchStrategy:
    layout = layout_for(mission)
    return st.tuples(*(st.floats(q.minimum, q.maximum, allow_nan=False) for q in layout.state))


MISSION = paper()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(state=_states(MISSION), step=st.integers(0, 5000), lag=st.integers(0, STEP_PERIOD - 1))
def test_state_round_trip_within_half_a_resolution(state: tuple[float, ...], step: int, lag: int) -> None:
    codec = AcousticCodec(MISSION, MISSION.link.resolve())
    payload = codec.encode(Broadcast("auv2", step, step * 0.1, state))
    decoded = codec.decode("auv3", "auv2", payload, step + lag)
    assert decoded is not None and decoded.step == step and decoded.t == pytest.approx(step * 0.1)
    for q, sent, got in zip(codec.layout.state, state, decoded.state, strict=True):
        error = sent - got
        if q.wrap:
            error = (error + math.pi) % (2 * math.pi) - math.pi
        assert abs(error) <= q.resolution / 2 + 1e-9, q.name
    assert not codec.counters.clamped


@settings(max_examples=100, deadline=None)
@given(
    offsets=st.lists(
        st.tuples(*(st.floats(-1.0, 1.0, allow_nan=False) for _ in range(3))), min_size=2, max_size=12
    )
)
def test_plan_points_within_half_the_plan_resolution_without_accumulating(offsets: list) -> None:
    codec = AcousticCodec(MISSION, MISSION.link.resolve())
    state = state_at(MISSION)
    # Steps of at most 1 m per axis in a 0.4-s spacing: within the field's bound (√3·2 m/s·0.4 s).
    points = np.array(state[:3]) + np.cumsum(np.array(offsets), axis=0)
    message = Broadcast("auv1", 3, 0.3, state, {}, pack_plan(points, np.array(state[:3])), 0.4)
    decoded = codec.decode("auv2", "auv1", codec.encode(message), 3)
    assert decoded is not None and decoded.plan_dt == pytest.approx(0.4)
    got = decoded.plan_positions()
    assert got.shape == points.shape
    assert np.max(np.abs(got - points)) <= 0.025 + 1e-6  # float32 offsets: a few µm more


@settings(max_examples=200, deadline=None)
@given(junk=st.binary(min_size=0, max_size=64))
def test_random_frames_decode_or_are_refused(junk: bytes) -> None:
    codec = AcousticCodec(MISSION, MISSION.link.resolve())
    decoded = codec.decode("auv2", "auv1", junk, 100)
    assert decoded is None or (len(decoded.state) == 12 and decoded.sender == "auv1")


def test_out_of_range_values_clamp_and_are_counted() -> None:
    codec = AcousticCodec(MISSION, MISSION.link.resolve())
    state = list(state_at(MISSION))
    state[0] = 1e4  # far outside the mission's box
    state[6] = 9.0  # u beyond the speed limit
    decoded = codec.decode("auv2", "auv1", codec.encode(Broadcast("auv1", 1, 0.1, tuple(state))), 1)
    assert decoded is not None
    assert decoded.state[0] == pytest.approx(codec.layout.state[0].maximum)
    assert decoded.state[6] == pytest.approx(MISSION.controller.linear_speed_limit_m_s)
    assert codec.counters.clamped == {"x": 1, "u": 1}


def test_refused_frames_are_counted() -> None:
    codec = AcousticCodec(MISSION, MISSION.link.resolve())
    payload = codec.encode(Broadcast("auv1", 1, 0.1, state_at(MISSION)))
    assert codec.decode("auv3", "auv2", payload, 1) is None  # auv1's state delivered as auv2's
    assert codec.decode("auv3", "auv1", payload[:5], 1) is None  # truncated
    assert codec.decode("auv3", "auv1", bytes([0xC0]) + payload[1:], 1) is None  # kind 3
    assert sum(codec.counters.refused.values()) == 3


def test_formation_entries_only_on_change_with_repetition_and_held_by_the_receiver() -> None:
    mission = paper("micromodem_psk", "link.formation_repeats=2")
    codec = AcousticCodec(mission, mission.link.resolve())
    state = state_at(mission)
    moving = FormationEntry((0.0, 1.0, 4.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0)
    sizes, decoded = [], []
    for step in range(6):
        t = step * 0.1
        # The head re-evaluates the same schedule every step: a new t_eval, the same line.
        entry = FormationEntry(tuple(moving.value(t)), moving.rate, t)
        if step >= 4:  # a new segment
            entry = FormationEntry((-5.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, t)
        payload = codec.encode(Broadcast("auv1", step, t, state, {"auv2": entry}))
        sizes.append(len(payload))
        decoded.append(codec.decode("auv2", "auv1", payload, step))
    entry_bytes = codec.layout.formation_bytes
    assert sizes == [16 + entry_bytes] * 2 + [16] * 2 + [16 + entry_bytes] * 2
    for step, message in enumerate(decoded):
        held = message.formation["auv2"]
        expected = moving.value(step * 0.1) if step < 4 else [-5.0, 0, 0, 0, 0, 0]
        np.testing.assert_allclose(held.value(step * 0.1), expected, atol=0.011)


def test_time_stamps_unwrap_to_the_latest_step_not_after_the_receivers() -> None:
    assert _unwrap_step(5, 5) == 5
    assert _unwrap_step(1023, 1024 + 3) == 1023
    assert _unwrap_step(3, 1024 + 3) == 1027
    assert _unwrap_step(4, 1024 + 3) == 4


def test_payload_codec_keeps_msgpack_for_the_shipped_presets() -> None:
    mission = load_mission(PAPER)
    codec = PayloadCodec(mission)
    assert codec.acoustic is None
    message = Broadcast("auv1", 2, 0.2, state_at(mission))
    from swarm.wire import encode

    assert codec.encode(message) == encode(message)
    assert codec.decode("auv2", "auv1", encode(message), 2) == message
    assert PayloadCodec(paper("modem", "link.codec=acoustic")).acoustic is not None


@pytest.mark.parametrize("preset", ["micromodem_fsk", "m64"])
def test_pending_entries_that_do_not_all_fit_take_turns(preset: str) -> None:
    # The 32-B FSK frame holds the state and one 15-B entry: one entry rides beside every state,
    # the first copies before the repeats. The M64's 16 B hold the state or one entry: an
    # entry's first copy every second transmission, auv3's and auv2's in turn.
    mission = paper(preset, "link.formation_briefing=0")
    codec = AcousticCodec(mission, mission.link.resolve())
    formation = {
        "auv2": FormationEntry((0.0, 1.0, 4.0, 0.0, 0.0, 0.0), (0.0,) * 6, 0.0),
        "auv3": FormationEntry((0.0, -2.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, 0.0),
    }
    held = []
    for step in range(4):
        payload = codec.encode(Broadcast("auv1", step, step * 0.1, state_at(mission), formation))
        decoded = codec.decode("auv2", "auv1", payload, step)
        held.append(None if decoded is None else sorted(decoded.formation))
    # Entries alone decode to nothing; they are held, and come with the next state.
    # The farthest down the chain first: auv3's entry has two hops to go.
    if preset == "micromodem_fsk":  # one entry beside every state: auv3's, auv2's, then repeats
        assert held == [["auv3"], ["auv2", "auv3"], ["auv2", "auv3"], ["auv2", "auv3"]]
        assert codec.counters.state_replaced == 0
    else:  # state; auv3's entry; state (with auv3's held); auv2's entry
        assert held == [[], None, ["auv3"], None]
        payload = codec.encode(Broadcast("auv1", 4, 0.4, state_at(mission), formation))
        assert sorted(codec.decode("auv2", "auv1", payload, 4).formation) == ["auv2", "auv3"]


def test_formation_starts_unwrap_to_the_nearest_step_past_or_future() -> None:
    assert _unwrap_near(5, 5) == 5
    assert _unwrap_near((1000 + 300) % STEP_PERIOD, 1000) == 1300  # relayed ahead
    assert _unwrap_near((1000 - 400) % STEP_PERIOD, 1000) == 600  # in force since
    assert _unwrap_near((1000 + 511) % STEP_PERIOD, 1000) == 1511
    assert _unwrap_near((1000 - 512) % STEP_PERIOD, 1000) == 488
    # The sender stays within FORMATION_LEAD_STEPS either side: 112 steps of latency resolve.
    assert FORMATION_LEAD_STEPS + 112 <= STEP_PERIOD // 2


_SCHEDULE_MISSION = paper("micromodem_psk", "link.formation_briefing=0")


def _entry_strategy() -> st.SearchStrategy:
    layout = layout_for(_SCHEDULE_MISSION)
    a = [st.floats(q.minimum, q.maximum, allow_nan=False) for q in layout.formation[:6]]
    rate = [st.floats(q.minimum, q.maximum, allow_nan=False) for q in layout.formation[6:]]
    return st.tuples(st.tuples(*a), st.tuples(*rate))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    step=st.integers(0, 5000),
    lag=st.integers(0, 112),
    current=_entry_strategy(),
    ahead=st.lists(st.tuples(st.integers(1, FORMATION_LEAD_STEPS), _entry_strategy()), max_size=2),
    agent=st.sampled_from(["auv2", "auv3"]),
)
def test_formation_schedule_round_trip(step: int, lag: int, current: tuple, ahead: list, agent: str) -> None:
    mission = _SCHEDULE_MISSION
    codec = AcousticCodec(mission, mission.link.resolve())
    dt = codec.layout.dt
    starts = sorted({offset for offset, _ in ahead})
    values = dict(ahead)
    upcoming = tuple(FormationEntry(*values[o], (step + o) * dt) for o in starts)
    now = FormationEntry(*current, step * dt)
    message = Broadcast("auv1", step, step * dt, state_at(mission), {agent: now}, upcoming={agent: upcoming})
    payload = codec.encode(message)
    assert len(payload) <= mission.link.resolve().transmission_bytes
    decoded = codec.decode("auv2", "auv1", payload, step + lag)
    assert decoded is not None
    sent = [(step, now), *((step + o, e) for o, e in zip(starts, upcoming, strict=True))]
    got = {round(e.t_eval / dt): e for e in [decoded.formation[agent], *decoded.upcoming.get(agent, ())]}
    # Every entry sent, or skipped as what the one before already says at its start (to within
    # a resolution of each field), is what the decoded schedule says at its start.
    assert set(got) <= {start for start, _ in sent} and step in got
    for start, entry in sent:
        in_force = got[max(s for s in got if s <= start)]
        exact = start in got  # sent itself: within half a resolution
        t = start * dt
        error = np.array(in_force.value(t)) - np.array(entry.value(t))
        error[5] = (error[5] + math.pi) % (2 * math.pi) - math.pi
        rates = np.abs(np.array(in_force.rate) - np.array(entry.rate))
        assert np.all(np.abs(error) <= (0.01 if exact else 0.03) + 1e-9), (start, exact)
        assert np.all(rates[:3] <= (0.0005 if exact else 0.0015) + 1e-9)
        assert np.all(rates[3:] <= (0.002 if exact else 0.006) + 1e-9)


def test_zero_rates_and_zero_offsets_are_sent_exactly() -> None:
    # An entry is in force for a whole segment: a rate sent as 2 mrad/s instead of 0 would turn
    # the formation by 0.06 rad over a 30-s segment.
    mission = _SCHEDULE_MISSION
    codec = AcousticCodec(mission, mission.link.resolve())
    entry = FormationEntry((0.0, -2.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, 0.0)
    decoded = codec.decode(
        "auv2", "auv1", codec.encode(Broadcast("auv1", 0, 0.0, state_at(mission), {"auv3": entry})), 0
    )
    held = decoded.formation["auv3"]
    assert held.rate == (0.0,) * 6
    np.testing.assert_allclose(held.value(100.0), entry.value(100.0), atol=1e-12)


@pytest.mark.parametrize("preset", MODEM_PRESETS)
def test_transmissions_with_segments_ahead_fit_the_presets_slot(preset: str) -> None:
    mission = paper(preset, "controller.leader_prediction=plan", "link.formation_briefing=0")
    link = mission.link.resolve()
    codec = AcousticCodec(mission, link)
    state = state_at(mission)
    plan = pack_plan(np.array(state[:3]) + np.outer(np.arange(6), [0.28, 0.0, 0.0]), np.array(state[:3]))
    for step in range(12):
        t = step * 0.1
        current = {
            a: FormationEntry((float(i), 1.0, 4.0, 0.0, 0.0, 0.0), (0.0,) * 6, t)
            for i, a in enumerate(("auv2", "auv3"))
        }
        upcoming = {
            a: (
                FormationEntry((-5.0, float(i), 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, 30.1),
                FormationEntry((0.4, -0.1, 0.0, 0.0, 0.0, 0.0), (-0.56, 0.07, 0.0, 0.0, 0.0, -0.08), 70.1),
            )
            for i, a in enumerate(("auv2", "auv3"))
        }
        payload = codec.encode(Broadcast("auv1", step, t, state, current, plan, 0.4, upcoming))
        assert len(payload) <= link.transmission_bytes, (preset, step, len(payload))
