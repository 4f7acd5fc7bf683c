"""Messages too large for one (``swarm.wire.parts``): a large team's delivery and link counters.

A receiver refuses a message over ``MAX_MESSAGE_BYTES`` unread; in a lockstep run the vehicle
then waits for that step's delivery to the end (a chain of 50 hung so). Split, every part fits,
and joined, in any order of arrival, the parts give back the message.
"""

from __future__ import annotations

import itertools

import msgpack
import pytest

from swarm.wire import (
    MAX_MESSAGE_BYTES,
    MAX_PARTS,
    MAX_STATS_ENTRIES,
    Broadcast,
    Delivery,
    FormationEntry,
    Stats,
    WireError,
    decode,
    encode,
)
from swarm.wire.parts import Parts, split_delivery, split_stats


def relaying_broadcast(index: int, entries: int) -> bytes:
    """The broadcast of ``auv{index}`` in a long chain: its state and ``entries`` formation
    vectors relayed for the vehicles below it (about 125 bytes each)."""
    vector = FormationEntry((-3.0, 0.1, 0.0, 0.0, 0.0, 0.0), (0.0, 0.01, 0.0, 0.0, 0.0, 0.0), 2.6)
    formation = {f"auv{index + 1 + j}": vector for j in range(entries)}
    state = tuple(0.1 * i + index for i in range(12))
    return encode(Broadcast(f"auv{index}", 26, 2.6, state, formation))


def chain_delivery() -> Delivery:
    """What auv7 of a chain of 50 was delivered at step 26: the broadcasts of auv1..auv13 but its
    own, relaying 49..37 vectors each (67 kB on the wire)."""
    items = tuple((f"auv{i}", relaying_broadcast(i, 50 - i)) for i in range(1, 14) if i != 7)
    return Delivery("emulator", 26, 2.6, "auv7", items)


def test_a_chain_of_50_delivery_is_refused_whole_and_rebuilt_from_its_parts() -> None:
    delivery = chain_delivery()
    whole = encode(delivery)
    assert len(whole) > MAX_MESSAGE_BYTES
    with pytest.raises(WireError, match="exceeds"):
        decode(whole)  # the cause: the receiver dropped it and waited for it
    parts, too_large = split_delivery(delivery)
    assert too_large == [] and len(parts) == 2
    sizes = [len(encode(part)) for part in parts]
    assert all(size <= MAX_MESSAGE_BYTES for size in sizes)
    for order in itertools.permutations(parts):
        joiner: Parts[Delivery] = Parts()
        got = [joiner.add(26, decode(encode(part))) for part in order]
        assert got[:-1] == [None] * (len(parts) - 1)
        assert got[-1] == delivery and joiner.pending() == []


def test_a_delivery_that_fits_stays_one_message_without_a_part_field() -> None:
    delivery = Delivery("emulator", 3, 0.3, "auv2", (("auv1", relaying_broadcast(1, 2)),))
    parts, too_large = split_delivery(delivery)
    assert parts == [delivery] and too_large == []
    assert "part" not in msgpack.unpackb(encode(delivery))
    assert Parts().add(3, decode(encode(delivery))) == delivery


def test_an_item_too_large_for_any_message_is_set_aside_and_the_step_still_delivers() -> None:
    big = ("auv1", b"\x00" * MAX_MESSAGE_BYTES)
    small = ("auv3", relaying_broadcast(3, 1))
    parts, too_large = split_delivery(Delivery("emulator", 1, 0.1, "auv2", (big, small)))
    assert too_large == [big]
    assert [part.items for part in parts] == [(small,)]
    parts, too_large = split_delivery(Delivery("emulator", 1, 0.1, "auv2", (big,)))
    assert too_large == [big] and [part.items for part in parts] == [()]


def test_parts_that_disagree_are_refused() -> None:
    parts, _ = split_delivery(chain_delivery())
    joiner: Parts[Delivery] = Parts()
    assert joiner.add(26, parts[0]) is None
    with pytest.raises(WireError, match="disagree"):
        joiner.add(26, Delivery("emulator", 26, 2.7, "auv7", parts[1].items, 1, 2))
    assert joiner.pending() == []


@pytest.mark.parametrize(
    ("part", "match"),
    [
        ([2, 2], "part < parts"),
        ([0, 1], "1 < parts"),
        ([0, MAX_PARTS + 1], "parts <="),
        ([-1, 2], "non-negative"),
        ([0], r"\[part, parts\]"),
        ("0/2", r"\[part, parts\]"),
    ],
)
def test_a_bad_part_field_is_refused(part: object, match: str) -> None:
    for message in (Delivery("emulator", 1, 0.1, "auv2", ()), Stats("emulator", 0, 0.0, {"a": 1})):
        data = msgpack.unpackb(encode(message))
        data["part"] = part
        with pytest.raises(WireError, match=match):
            decode(msgpack.packb(data, use_bin_type=True))


def link_counters(n: int) -> dict[str, dict[str, float]]:
    """The emulator's counters of every ordered pair in a team of ``n`` (its 15 fields)."""
    fields = ["sent", "delivered", "dropped_range", "dropped_loss", "dropped_queue", "dropped_outage"]
    fields += ["dropped_collision", "dropped_half_duplex", "frames_sent", "frames_delivered"]
    fields += ["bits_on_air", "mean_delay_s", "max_delay_s", "mean_distance_m", "mean_payload_bytes"]
    ids = [f"auv{i}" for i in range(1, n + 1)]
    return {
        f"{a}->{b}": {f: float(i) + 0.5 if f.startswith("mean") else i for i, f in enumerate(fields)}
        for a, b in itertools.permutations(ids, 2)
    }


def test_the_link_counters_of_a_chain_of_50_go_in_parts_and_come_back_whole() -> None:
    stats = Stats("emulator", 0, 0.0, {"links": link_counters(50), "dropped": {}, "codec": {"bytes": 7}})
    assert len(stats.stats["links"]) == 2450 > MAX_STATS_ENTRIES
    with pytest.raises(WireError):
        decode(encode(stats))  # over the size and the entries a map may have
    parts = split_stats(stats)
    assert len(parts) > 1
    for part in parts:
        assert len(encode(part)) <= MAX_MESSAGE_BYTES
        assert all(len(v) <= MAX_STATS_ENTRIES for v in part.stats.values() if isinstance(v, dict))
    joiner: Parts[Stats] = Parts()
    got = [joiner.add("stats/emulator/emulator", decode(encode(part))) for part in reversed(parts)]
    assert got[-1] is not None and got[-1].stats == stats.stats and got[-1].parts == 1
    assert split_stats(Stats("auv1", 5, 0.5, {"steps": 5})) == [Stats("auv1", 5, 0.5, {"steps": 5})]


def test_counters_that_fit_no_message_are_refused_by_the_splitter() -> None:
    with pytest.raises(WireError, match="fit no message"):
        split_stats(Stats("auv1", 0, 0.0, {"note": "x" * MAX_MESSAGE_BYTES}))
