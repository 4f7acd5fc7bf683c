"""Messages too large for one, as parts of at most ``MAX_MESSAGE_BYTES`` each, and back.

A receiver refuses a message over ``MAX_MESSAGE_BYTES`` before parsing it. Two messages of the
runtime outgrow that in a large team:

- a step's **delivery** to one vehicle: in a chain of 50 each broadcast relays the formation
  vectors of every vehicle below its sender (about 6 KB for the head's), and a vehicle in range
  of a dozen of them is delivered some 67 KB in a step;
- the emulator's **counters**: one entry per ordered pair of vehicles, about 270 bytes each
  (2450 pairs, 0.67 MB, in a chain of 50; more than ``MAX_STATS_ENTRIES`` of them beyond 32).

Their sender splits them (``split_delivery``, ``split_stats``) into ``parts`` messages, each
numbered ``part`` and under the bound, and the receiver joins them once every part is in
(``Parts``). A message that fits stays one message, as before.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable
from typing import Any, Generic, TypeVar

import msgpack

from swarm.wire.messages import (
    MAX_MESSAGE_BYTES,
    MAX_PARTS,
    MAX_STATS_ENTRIES,
    Delivery,
    Stats,
    WireError,
    encode,
)

_CONTAINER_HEADER_BYTES = 5
"""The most a msgpack array or map header takes (32-bit length)."""
_WIDEST = 2**32
"""A part number in its widest encoding, to size the envelope once for every part."""


def _packed(value: object) -> int:
    return len(msgpack.packb(value, use_bin_type=True))


def split_delivery(
    delivery: Delivery, limit: int = MAX_MESSAGE_BYTES
) -> tuple[list[Delivery], list[tuple[str, bytes]]]:
    """``delivery`` as the parts to send, each encoding to at most ``limit`` bytes, their items
    in the delivery's order, and the items that fit no message even alone (the caller drops and
    counts them). One part, ``delivery`` itself, when it fits; at least one part always, empty
    when every item is too large, so the receiver's step still completes. Raises ``WireError``
    when it would take more than ``MAX_PARTS`` parts."""
    if len(encode(delivery)) <= limit:
        return [delivery], []
    envelope = len(encode(dataclasses.replace(delivery, items=(), part=_WIDEST, parts=_WIDEST)))
    budget = limit - envelope - _CONTAINER_HEADER_BYTES
    groups: list[list[tuple[str, bytes]]] = [[]]
    used = 0
    too_large: list[tuple[str, bytes]] = []
    for sender, payload in delivery.items:
        size = _packed([sender, payload])
        if size > budget:
            too_large.append((sender, payload))
            continue
        if used + size > budget:
            groups.append([])
            used = 0
        groups[-1].append((sender, payload))
        used += size
    if len(groups) > MAX_PARTS:
        raise WireError(f"delivery of {len(delivery.items)} items needs {len(groups)} parts")
    if len(groups) == 1:  # what is left fits one message
        return [dataclasses.replace(delivery, items=tuple(groups[0]))], too_large
    return [
        dataclasses.replace(delivery, items=tuple(items), part=i, parts=len(groups))
        for i, items in enumerate(groups)
    ], too_large


def split_stats(stats: Stats, limit: int = MAX_MESSAGE_BYTES) -> list[Stats]:
    """``stats`` as the parts to send, each encoding to at most ``limit`` bytes and holding at
    most ``MAX_STATS_ENTRIES`` entries a map: the top-level entries packed whole where they fit,
    a map too large for one part spread entry by entry (``join_stats`` merges it back). Raises
    ``WireError`` for an entry that fits no part, or more than ``MAX_PARTS`` parts."""
    if len(encode(stats)) <= limit and all(
        len(v) <= MAX_STATS_ENTRIES for v in stats.stats.values() if isinstance(v, dict)
    ):
        return [stats]
    envelope = len(encode(dataclasses.replace(stats, stats={}, part=_WIDEST, parts=_WIDEST)))
    budget = limit - envelope - 2 * _CONTAINER_HEADER_BYTES
    # Units: (key, None, value) whole, or (key, subkey, value) for one entry of a large map. A
    # part's encoding is at most the sum of its units' ({key: value} or {key: {subkey: value}})
    # plus one map header, since units of one map share its key.
    units: list[tuple[str, str | None, Any, int]] = []
    for key, value in stats.stats.items():
        size = _packed({key: value})
        if size <= budget and not (isinstance(value, dict) and len(value) > MAX_STATS_ENTRIES):
            units.append((key, None, value, size))
        elif isinstance(value, dict):
            units += [(key, sub, item, _packed({key: {sub: item}})) for sub, item in value.items()]
        else:
            raise WireError(f"stats[{key}]: {size} bytes fit no message")
    groups: list[dict[str, Any]] = [{}]
    used = 0
    for key, sub, value, size in units:
        if size > budget:
            raise WireError(f"stats[{key}][{sub}]: {size} bytes fit no message")
        group = groups[-1]
        full = sub is not None and isinstance(group.get(key), dict) and len(group[key]) >= MAX_STATS_ENTRIES
        if used + size > budget or full:
            groups.append({})
            group, used = groups[-1], 0
        if sub is None:
            group[key] = value
        else:
            group.setdefault(key, {})[sub] = value
        used += size
    if len(groups) > MAX_PARTS:
        raise WireError(f"stats need {len(groups)} parts")
    if len(groups) == 1:
        return [dataclasses.replace(stats, stats=groups[0])]
    return [dataclasses.replace(stats, stats=g, part=i, parts=len(groups)) for i, g in enumerate(groups)]


def join_deliveries(parts: list[Delivery]) -> Delivery:
    """The parts of one step's delivery, in part order, as one ``Delivery`` (``parts`` = 1)."""
    items = tuple(item for part in parts for item in part.items)
    return dataclasses.replace(parts[0], items=items, part=0, parts=1)


def join_stats(parts: list[Stats]) -> Stats:
    """The parts of one process's counters, in part order, as one ``Stats``: top-level maps
    spread over several parts merged."""
    merged: dict[str, Any] = {}
    for part in parts:
        for key, value in part.stats.items():
            if isinstance(value, dict) and isinstance(merged.get(key), dict):
                merged[key].update(value)
            else:
                merged[key] = dict(value) if isinstance(value, dict) else value
    return dataclasses.replace(parts[0], stats=merged, part=0, parts=1)


M = TypeVar("M", Delivery, Stats)


class Parts(Generic[M]):
    """A receiver's parts of split messages of one kind, by the caller's key (a delivery's
    step; a process's stats key), until each message is whole."""

    def __init__(self) -> None:
        self._held: dict[Hashable, dict[int, M]] = {}

    def add(self, key: Hashable, message: M) -> M | None:
        """Take one message; return it whole once every part with this ``key`` is in (a message
        of one part at once), else None. A part whose count, step or time contradicts the
        others' raises ``WireError`` and the parts held for ``key`` are dropped; a repeated part
        replaces the first."""
        if message.parts == 1:
            return message
        held = self._held.setdefault(key, {})
        first = next(iter(held.values()), message)
        if (first.parts, first.step, first.t) != (message.parts, message.step, message.t):
            del self._held[key]
            raise WireError("parts that disagree on their count, step or time")
        held[message.part] = message
        if len(held) < message.parts:
            return None
        del self._held[key]
        ordered = [held[i] for i in range(message.parts)]
        if isinstance(message, Delivery):
            return join_deliveries(ordered)  # type: ignore[arg-type, return-value]
        return join_stats(ordered)  # type: ignore[arg-type, return-value]

    def pending(self) -> list[Hashable]:
        """The keys with some parts in and others still missing."""
        return list(self._held)
