"""The message schema (swarm.wire): encode/decode round trips and rejection of bad messages.

- A Broadcast (with formation entries) and a Command (built from the paper mission's reference
  and formation) survive encode → decode unchanged, bit for bit in every float.
- A table of malformed messages, each raising WireError: corrupt msgpack, wrong version, unknown
  kind, missing or extra fields, wrong lengths, non-finite or non-numeric values, bad step, too
  large a payload, a non-map top level, malformed formation entries, invalid command segments.
- Property tests (hypothesis): random bytes, and random byte flips and truncations of a valid
  encoded broadcast, either decode to a valid message or raise WireError, never anything else.
"""

from __future__ import annotations

import copy
import math
import re
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.mission import Mission, load_mission
from swarm.wire import (
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    Broadcast,
    Command,
    FormationEntry,
    WireError,
    decode,
    encode,
)
from tests.support.repo import PAPER

STATE = (-3.0, -3.0, -3.0, 0.01, -0.02, 0.3, 0.5, 0.0, -0.1, 0.0, 0.001, -0.2)


def make_broadcast() -> Broadcast:
    return Broadcast(
        sender="auv1",
        step=800,
        t=80.0,
        state=STATE,
        formation={
            "auv2": FormationEntry(
                (-5.1, 0.6, 0.0, 0.0, 0.0, -0.9), (-0.56, 0.07, 0.0, 0.0, 0.0, -0.08), 80.0
            ),
            "auv3": FormationEntry((0.0, -1.3, 0.0, 0.0, 0.0, 1.8), (0.0, -0.14, 0.0, 0.0, 0.0, 0.16), 80.0),
        },
    )


def raw_broadcast() -> dict[str, Any]:
    return msgpack.unpackb(encode(make_broadcast()), raw=False)


def raw_command() -> dict[str, Any]:
    mission = load_mission(PAPER)
    return msgpack.unpackb(
        encode(Command("coord", 0, 0.0, tuple(mission.reference), tuple(mission.formation))), raw=False
    )


def pack(data: Any) -> bytes:
    return msgpack.packb(data, use_bin_type=True)


# ---- round trips -----------------------------------------------------------------------------
def test_broadcast_round_trip() -> None:
    message = make_broadcast()
    payload = encode(message)
    assert isinstance(payload, bytes)
    assert len(payload) < 1024
    decoded = decode(payload)
    assert decoded == message
    assert isinstance(decoded, Broadcast)
    assert decoded.kind == "broadcast"
    assert decoded.state == STATE
    assert decoded.formation["auv2"].value(90.0) == pytest.approx([-10.7, 1.3, 0, 0, 0, -1.7])
    assert decoded.formation["auv3"].value(80.0) == [0.0, -1.3, 0.0, 0.0, 0.0, 1.8]


def test_broadcast_without_formation_and_extreme_floats_round_trip() -> None:
    state = (1e-300, -1e300, 5e-324, 0.1, -0.0, 1.0 / 3.0, math.pi, -math.e, 2.0**-40, 1e15, 7.0, -7.0)
    message = Broadcast("auv3", 0, 0.0, state)
    decoded = decode(encode(message))
    assert decoded == message
    assert all(a.hex() == b.hex() for a, b in zip(decoded.state, state, strict=True))  # bit-exact
    assert decoded.formation == {}


def test_command_round_trip(paper_mission: Mission) -> None:
    mission = paper_mission
    message = Command("coordinator", 12, 1.2, tuple(mission.reference), tuple(mission.formation))
    decoded = decode(encode(message))
    assert isinstance(decoded, Command)
    assert decoded == message
    assert decoded.kind == "command"
    assert len(decoded.reference) == 2 and len(decoded.formation) == 4
    # The decoded schedule gives the mission's own values.
    assert decoded.reference[1].pose.value(80.0).tolist() == pytest.approx([51.3, -3, 7.3, 0, 0, 0])
    assert decoded.formation[2].vectors["auv2"].value(80.0).tolist() == pytest.approx(
        [-5.1, 0.6, 0, 0, 0, -0.9]
    )
    assert decoded.formation[3].end_s == 110.0


def test_integers_decode_as_floats() -> None:
    raw = raw_broadcast()
    raw["state"] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
    raw["t"] = 3
    decoded = decode(pack(raw))
    assert isinstance(decoded, Broadcast)
    assert decoded.state == tuple(float(i) for i in range(1, 13))
    assert all(type(v) is float for v in decoded.state)
    assert type(decoded.t) is float


def test_decode_accepts_bytearray_and_memoryview() -> None:
    payload = encode(make_broadcast())
    assert decode(bytearray(payload)) == make_broadcast()
    assert decode(memoryview(payload)) == make_broadcast()


# ---- malformed messages ----------------------------------------------------------------------
def edited(base: str, **changes: Any) -> bytes:
    """The valid broadcast (or command), with fields replaced; a value of ... deletes the field."""
    raw = copy.deepcopy(raw_broadcast() if base == "broadcast" else raw_command())
    for key, value in changes.items():
        if value is ...:
            del raw[key]
        else:
            raw[key] = value
    return pack(raw)


def with_formation(entry: Any, key: Any = "auv2") -> bytes:
    raw = raw_broadcast()
    raw["formation"] = {key: entry}
    return pack(raw)


def with_reference(segment: dict[str, Any]) -> bytes:
    raw = raw_command()
    raw["reference"] = [segment]
    return pack(raw)


GOOD_A = [0.0] * 6
VALID_PAYLOAD = encode(make_broadcast())

BAD_PAYLOADS: list[tuple[str, bytes, str]] = [
    ("truncated", VALID_PAYLOAD[:-7], "not msgpack"),
    ("truncated_to_one_byte", VALID_PAYLOAD[:1], "not msgpack"),
    ("trailing_garbage", VALID_PAYLOAD + b"\x01", "not msgpack"),
    ("empty", b"", "not msgpack"),
    ("reserved_byte", b"\xc1", "not msgpack"),
    ("version_2", edited("broadcast", v=2), "schema version 2"),
    ("version_0", edited("broadcast", v=0), "schema version 0"),
    ("version_string", edited("broadcast", v="1"), "schema version '1'"),
    ("version_missing", edited("broadcast", v=...), "schema version None"),
    ("unknown_kind", edited("broadcast", kind="gossip"), "unknown kind 'gossip'"),
    ("kind_missing", edited("broadcast", kind=...), "unknown kind None"),
    ("missing_state", edited("broadcast", state=...), "broadcast fields"),
    ("missing_formation", edited("broadcast", formation=...), "broadcast fields"),
    ("missing_sender", edited("broadcast", sender=...), "sender"),
    ("missing_step", edited("broadcast", step=...), "step"),
    ("missing_t", edited("broadcast", t=...), "t: expected a number"),
    ("extra_field", edited("broadcast", extra=1), "broadcast fields"),
    ("command_field_in_broadcast", edited("broadcast", reference=[]), "broadcast fields"),
    ("state_11", edited("broadcast", state=list(STATE[:11])), "state: expected 12 numbers"),
    ("state_13", edited("broadcast", state=[*STATE, 0.0]), "state: expected 12 numbers"),
    ("state_not_list", edited("broadcast", state={"x": 1.0}), "state: expected 12 numbers"),
    ("state_nan", edited("broadcast", state=[*STATE[:5], math.nan, *STATE[6:]]), "state[5]: not finite"),
    ("state_inf", edited("broadcast", state=[math.inf, *STATE[1:]]), "state[0]: not finite"),
    ("state_minus_inf", edited("broadcast", state=[*STATE[:11], -math.inf]), "state[11]: not finite"),
    (
        "state_string",
        edited("broadcast", state=[*STATE[:3], "0.5", *STATE[4:]]),
        "state[3]: expected a number",
    ),
    ("state_bool", edited("broadcast", state=[True, *STATE[1:]]), "state[0]: expected a number"),
    ("state_none", edited("broadcast", state=[*STATE[:11], None]), "state[11]: expected a number"),
    ("state_bytes", edited("broadcast", state=[b"\x00", *STATE[1:]]), "state[0]: expected a number"),
    ("t_nan", edited("broadcast", t=math.nan), "t: not finite"),
    ("t_string", edited("broadcast", t="80"), "t: expected a number"),
    ("step_bool", edited("broadcast", step=True), "step: expected a non-negative integer"),
    ("step_negative", edited("broadcast", step=-1), "step: expected a non-negative integer"),
    ("step_float", edited("broadcast", step=800.0), "step: expected a non-negative integer"),
    ("step_string", edited("broadcast", step="800"), "step: expected a non-negative integer"),
    ("sender_empty", edited("broadcast", sender=""), "sender"),
    ("sender_too_long", edited("broadcast", sender="a" * 33), "sender"),
    ("sender_number", edited("broadcast", sender=1), "sender"),
    ("huge_payload", b"\x00" * (MAX_MESSAGE_BYTES + 1), "exceeds"),
    ("huge_valid_msgpack", edited("broadcast", sender="x" * (MAX_MESSAGE_BYTES + 10)), "exceeds"),
    ("top_level_list", pack([1, "broadcast", "auv1", 0, 0.0]), "not a map"),
    ("top_level_int", pack(1), "not a map"),
    ("top_level_nil", pack(None), "not a map"),
    ("int_map_key", pack({1: 1}), "not msgpack"),
    ("formation_not_map", edited("broadcast", formation=[1, 2]), "formation: expected a map"),
    (
        "formation_too_many",
        edited("broadcast", formation={f"a{i}": [GOOD_A, GOOD_A, 0.0] for i in range(65)}),
        "64",
    ),
    ("formation_two_parts", with_formation([GOOD_A, GOOD_A]), "formation[auv2]: expected [a, rate, t_eval]"),
    ("formation_four_parts", with_formation([GOOD_A, GOOD_A, 0.0, 0.0]), "formation[auv2]: expected"),
    ("formation_not_list", with_formation({"a": GOOD_A}), "formation[auv2]: expected"),
    ("formation_short_a", with_formation([[0.0] * 5, GOOD_A, 0.0]), "formation[auv2].a: expected 6 numbers"),
    ("formation_long_rate", with_formation([GOOD_A, [0.0] * 7, 0.0]), "formation[auv2].rate: expected 6"),
    (
        "formation_nan",
        with_formation([[math.nan, *GOOD_A[1:]], GOOD_A, 0.0]),
        "formation[auv2].a[0]: not finite",
    ),
    ("formation_inf_t", with_formation([GOOD_A, GOOD_A, math.inf]), "formation[auv2].t: not finite"),
    ("formation_string_t", with_formation([GOOD_A, GOOD_A, "now"]), "formation[auv2].t: expected a number"),
    ("formation_empty_key", with_formation([GOOD_A, GOOD_A, 0.0], key=""), "formation key"),
    ("formation_bytes_key", with_formation([GOOD_A, GOOD_A, 0.0], key=b"auv2"), "formation key"),
    ("command_missing_reference", edited("command", reference=...), "command fields"),
    ("command_extra_field", edited("command", state=list(STATE)), "command fields"),
    ("command_reference_not_list", edited("command", reference={"a": 1}), "reference: expected a list"),
    ("command_empty_reference", edited("command", reference=[]), "empty reference"),
    ("command_too_many_segments", edited("command", formation=[{}] * 257), "at most 256"),
    (
        "command_end_before_start",
        with_reference({"start_s": 10.0, "end_s": 5.0, "pose": {"a": GOOD_A, "b": GOOD_A}}),
        "end_s (5.0) must be after start_s (10.0)",
    ),
    (
        "command_short_pose",
        with_reference({"start_s": 0.0, "end_s": 5.0, "pose": {"a": [0.0] * 5, "b": GOOD_A}}),
        "command segments invalid",
    ),
    (
        "command_nan_pose",
        with_reference({"start_s": 0.0, "end_s": 5.0, "pose": {"a": [math.nan] * 6, "b": GOOD_A}}),
        "finite",
    ),
    (
        "command_extra_segment_key",
        with_reference({"start_s": 0.0, "end_s": 5.0, "pose": {"a": GOOD_A, "b": GOOD_A}, "speed": 1}),
        "Extra inputs are not permitted",
    ),
    ("command_segment_not_map", edited("command", formation=[[0, 1]]), "command segments invalid"),
]


@pytest.mark.parametrize(("name", "payload", "fragment"), BAD_PAYLOADS, ids=[c[0] for c in BAD_PAYLOADS])
def test_decode_rejects(name: str, payload: bytes, fragment: str) -> None:
    with pytest.raises(WireError) as info:
        decode(payload)
    assert fragment in str(info.value), str(info.value)


def test_non_bytes_payload_is_rejected() -> None:
    with pytest.raises(WireError, match="not bytes"):
        decode("a string")  # type: ignore[arg-type]
    with pytest.raises(WireError, match="not bytes"):
        decode(None)  # type: ignore[arg-type]


def test_the_edits_start_from_valid_messages() -> None:
    """The table's payloads are invalid because of their edit, not because of the base message."""
    assert decode(edited("broadcast")) == make_broadcast()
    assert isinstance(decode(edited("command")), Command)
    assert isinstance(decode(with_formation([GOOD_A, GOOD_A, 0.0])), Broadcast)
    good = decode(with_reference({"start_s": 0.0, "end_s": 5.0, "pose": {"a": GOOD_A, "b": GOOD_A}}))
    assert isinstance(good, Command) and good.reference[0].end_s == 5.0
    assert SCHEMA_VERSION == 1


@pytest.mark.parametrize("version", [True, 1.0])
def test_version_must_be_the_integer_1(version: Any) -> None:
    with pytest.raises(WireError):
        decode(edited("broadcast", v=version))


# ---- property tests --------------------------------------------------------------------------
def check_decode_outcome(payload: bytes) -> None:
    """decode either returns a valid message or raises WireError; nothing else."""
    try:
        message = decode(payload)
    except WireError:
        return
    assert isinstance(message, Broadcast | Command)
    assert isinstance(message.step, int) and message.step >= 0
    assert math.isfinite(message.t)
    if isinstance(message, Broadcast):
        assert len(message.state) == 12
        assert all(isinstance(v, float) and math.isfinite(v) for v in message.state)
        for entry in message.formation.values():
            assert len(entry.a) == 6 and len(entry.rate) == 6
            assert all(math.isfinite(v) for v in (*entry.a, *entry.rate, entry.t_eval))
    # What decodes re-encodes to something that decodes to the same message.
    assert decode(encode(message)) == message


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_random_bytes_never_raise_anything_but_wire_error(payload: bytes) -> None:
    check_decode_outcome(payload)


@settings(max_examples=300, deadline=None)
@given(
    flips=st.lists(
        st.tuples(st.integers(0, len(VALID_PAYLOAD) - 1), st.integers(0, 255)), min_size=1, max_size=8
    ),
    cut=st.one_of(st.none(), st.integers(0, len(VALID_PAYLOAD))),
)
def test_mutated_broadcast_never_raises_anything_but_wire_error(
    flips: list[tuple[int, int]], cut: int | None
) -> None:
    payload = bytearray(VALID_PAYLOAD)
    for position, value in flips:
        payload[position] = value
    if cut is not None:
        payload = payload[:cut]
    check_decode_outcome(bytes(payload))


@settings(max_examples=300, deadline=None)
@given(
    cut=st.integers(0, len(VALID_PAYLOAD) - 1),
    insert=st.binary(min_size=0, max_size=16),
)
def test_truncated_or_spliced_broadcast_never_raises_anything_but_wire_error(cut: int, insert: bytes) -> None:
    check_decode_outcome(VALID_PAYLOAD[:cut])
    check_decode_outcome(VALID_PAYLOAD[:cut] + insert + VALID_PAYLOAD[cut:])


@settings(max_examples=300, deadline=None)
@given(
    sender=st.from_regex(r"\A[a-z][a-z0-9_]{0,31}\Z"),
    step=st.integers(0, 2**63 - 1),
    t=st.floats(allow_nan=False, allow_infinity=False),
    state=st.tuples(*[st.floats(allow_nan=False, allow_infinity=False)] * 12),
    entries=st.dictionaries(
        st.from_regex(r"\A[a-z][a-z0-9_]{0,31}\Z"),
        st.tuples(
            st.tuples(*[st.floats(allow_nan=False, allow_infinity=False)] * 6),
            st.tuples(*[st.floats(allow_nan=False, allow_infinity=False)] * 6),
            st.floats(allow_nan=False, allow_infinity=False),
        ),
        max_size=4,
    ),
)
def test_any_valid_broadcast_round_trips(
    sender: str,
    step: int,
    t: float,
    state: tuple[float, ...],
    entries: dict[str, tuple[tuple[float, ...], tuple[float, ...], float]],
) -> None:
    message = Broadcast(sender, step, t, state, {k: FormationEntry(*v) for k, v in entries.items()})
    decoded = decode(encode(message))
    assert decoded == message
    assert [v.hex() for v in decoded.state] == [v.hex() for v in state]


def test_runtime_messages_round_trip() -> None:
    from swarm.wire import Delivery, Done, Telemetry, Tick, Truth

    inner = encode(make_broadcast())
    messages = [
        Tick("coordinator", 7, 0.7, commands=1, stop=False),
        Truth("auv2", 7, 0.7, tuple(float(i) for i in range(12))),
        Delivery("emulator", 7, 0.7, "auv3", (("auv2", inner), ("auv1", inner))),
        Done("auv2", 7, 0.7),
        Telemetry("auv2", 7, 0.7, {"x": 1.5, "status": "Solve_Succeeded", "leader_msg_age_s": float("nan")}),
    ]
    for message in messages:
        decoded = decode(encode(message))
        assert type(decoded) is type(message)
        assert decoded.step == 7 and decoded.sender == message.sender
    delivery = decode(encode(messages[2]))
    assert delivery.items[0] == ("auv2", inner) and decode(delivery.items[1][1]) == make_broadcast()
    telemetry = decode(encode(messages[4]))
    assert telemetry.row["status"] == "Solve_Succeeded" and math.isnan(telemetry.row["leader_msg_age_s"])


def test_truth_says_the_step_before_it_is_done_only_when_it_is() -> None:
    """``finished_previous`` is on the wire only when true, so a truth without it (a sender that
    reports ``done`` on its own) reads as before; step 0 follows no step."""
    import msgpack

    from swarm.wire import Truth

    state = tuple(float(i) for i in range(12))
    finished = Truth("auv2", 7, 0.7, state, transmitted=False, finished_previous=True)
    assert decode(encode(finished)) == finished
    plain = Truth("auv2", 7, 0.7, state)
    assert "finished_previous" not in msgpack.unpackb(encode(plain))
    assert decode(encode(plain)).finished_previous is False
    with pytest.raises(WireError, match="step 0"):
        decode(encode(Truth("auv2", 0, 0.0, state, finished_previous=True)))


@pytest.mark.parametrize(
    "payload",
    [
        {"kind": "tick", "commands": -1, "stop": False},
        {"kind": "tick", "commands": 0, "stop": "no"},
        {"kind": "truth", "state": [0.0] * 11},
        {"kind": "truth", "state": [0.0] * 12, "transmitted": True, "finished_previous": False},
        {"kind": "truth", "state": [0.0] * 12, "transmitted": True, "finished_previous": 1},
        {"kind": "truth", "state": [0.0] * 12, "transmitted": True, "finished": True},
        {"kind": "delivery", "receiver": "auv2", "items": [["auv1", "not-bytes"]]},
        {"kind": "delivery", "receiver": "Bad Id", "items": []},
        {"kind": "telemetry", "row": {"x": [1, 2]}},
        {"kind": "done", "extra": 1},
    ],
)
def test_runtime_messages_rejected(payload: dict) -> None:
    import msgpack

    data = {"v": 1, "sender": "auv2", "step": 1, "t": 0.1, **payload}
    with pytest.raises(WireError):
        decode(msgpack.packb(data, use_bin_type=True))


_FLOATS = st.floats(allow_nan=False, allow_infinity=False)
_ENTRY = st.tuples(st.tuples(*[_FLOATS] * 6), st.tuples(*[_FLOATS] * 6), _FLOATS)


@settings(max_examples=200, deadline=None)
@given(
    upcoming=st.dictionaries(
        st.from_regex(r"\A[a-z][a-z0-9_]{0,31}\Z"), st.lists(_ENTRY, min_size=1, max_size=8), max_size=4
    )
)
def test_any_broadcast_with_upcoming_segments_round_trips(upcoming: dict[str, list]) -> None:
    # The formation segments relayed ahead of their start: per agent, the entries in order.
    message = Broadcast(
        "auv1",
        5,
        0.5,
        STATE,
        {},
        upcoming={k: tuple(FormationEntry(*e) for e in entries) for k, entries in upcoming.items()},
    )
    decoded = decode(encode(message))
    assert decoded == message


def test_a_broadcast_without_upcoming_segments_has_no_upcoming_field() -> None:
    # The runtime's broadcast on the older presets stays byte for byte what it was.
    assert "upcoming" not in raw_broadcast()


@pytest.mark.parametrize(
    ("upcoming", "fragment"),
    [
        ([], "upcoming: expected a map"),
        ({"auv2": []}, "upcoming[auv2]: expected a list of 1-8 entries"),
        ({"auv2": [[[0.0] * 6, [0.0] * 6, 1.0]] * 9}, "upcoming[auv2]: expected a list of 1-8 entries"),
        ({"auv2": [[[0.0] * 5, [0.0] * 6, 1.0]]}, "formation[auv2].a: expected 6 numbers"),
        ({"auv2": [[[0.0] * 6, [0.0] * 6, float("nan")]]}, "formation[auv2].t: not finite"),
        ({"Bad id": [[[0.0] * 6, [0.0] * 6, 1.0]]}, "upcoming key"),
    ],
)
def test_bad_upcoming_segments_are_refused(upcoming: Any, fragment: str) -> None:
    raw = raw_broadcast()
    raw["upcoming"] = upcoming
    with pytest.raises(WireError, match=re.escape(fragment)):
        decode(pack(raw))
