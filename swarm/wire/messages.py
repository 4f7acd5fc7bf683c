"""The message schema, defined once: what travels between processes, and how it is encoded.

Every message is a msgpack map with ``v`` (schema version), ``kind``, ``sender``, ``step`` and
``t`` (the sender's control step and mission time [s]). Decoding validates types, lengths and
finiteness and raises ``WireError`` for anything else; callers drop and count such messages.
The single-process simulation passes its messages through the same encode/decode, so both
drivers see bit-identical numbers.

Kinds:
- ``broadcast`` (agent → acoustic channel): the sender's state ξ (12 floats; position [m; NED],
  Euler angles [rad], velocities [m/s, rad/s; body]) and the formation vectors it relays down the
  chain: ``formation[agent] = [a (6), rate (6), t_eval]`` meaning A(t) = a + rate·(t − t_eval)
  [m; NED, rad; m/s, rad/s], the vector in effect at the sender's time; and, when the link relays
  the schedule ahead (``link.formation_ahead``), ``upcoming[agent] = [[a, rate, t_eval], ...]``,
  the segments still to come, each applying from its ``t_eval`` on (until a later one starts).
  Absent when empty.
- ``command`` (coordinator → chain head): AUV1's reference and the formation schedule, as the
  mission's own segment types (validated by the same pydantic models as the mission file).

Runtime kinds (the multi-process runtime's clock and bookkeeping):
- ``tick`` (coordinator → all): step k may start at mission time t; ``commands`` counts the
  commands sent to the head so far (the head waits until it holds that many); ``active`` lists
  the agents still alive; ``stop`` ends the run.
- ``truth`` (agent → emulator): the sender's true state ξ at t (simulation only: the channel
  needs true positions; no agent ever subscribes to it), and whether it transmitted at t.
- ``delivery`` (emulator → one agent): the acoustic messages that reached ``receiver`` by t, as
  ``[sender, payload]`` pairs, in arrival order. One per agent per step, possibly empty; split
  into parts (``part`` = [part, parts]) where it would exceed ``MAX_MESSAGE_BYTES``.
- ``done`` (agent → coordinator): the sender finished step k.
- ``telemetry`` (agent → launcher): one time-series row (``swarm.results.AGENT_COLUMNS``).
- ``stats`` (any process → launcher, at its end): its counters (link counters, drops, misses);
  split into parts (``part``) where they would exceed one message.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from swarm.mission import AGENT_ID_PATTERN, MAX_TEAM, FormationSegment, ReferenceSegment

SCHEMA_VERSION = 1
MAX_MESSAGE_BYTES = 64 * 1024
MAX_FORMATION_ENTRIES = MAX_TEAM
"""Formation entries a broadcast may relay, and ids a tick may list: a whole team's."""
MAX_UPCOMING = 8
"""Upcoming formation segments a broadcast may carry per agent."""
FORMATION_LEAD_STEPS = 400
"""An upcoming formation segment is relayed at most this many control steps before it starts
(and the acoustic codec re-stamps an entry in force at most this many steps after its start):
the codec's 10-bit time stamps then resolve for any relay latency up to 112 steps."""
MAX_PLAN_POINTS = 64
MAX_SEGMENTS = 256
ID_MAX_LENGTH = 32
_ID = re.compile(AGENT_ID_PATTERN)


class WireError(ValueError):
    """A message that is not a valid message of this schema."""


@dataclass(frozen=True)
class FormationEntry:
    a: tuple[float, ...]
    """A at t_eval [m; NED, rad], 6 values."""
    rate: tuple[float, ...]
    """dA/dt [m/s; NED, rad/s], 6 values."""
    t_eval: float
    """Mission time at which ``a`` holds [s]; also the time from which the entry applies, until
    the next entry of the agent's schedule starts (``agents.knowledge.FormationSchedule``)."""

    def value(self, t: float) -> list[float]:
        return self.values(np.array([t]))[0].tolist()

    def values(self, times: np.ndarray) -> np.ndarray:
        """``value`` at each of ``times`` [s], shape (len(times), 6)."""
        return np.asarray(self.a) + np.outer(np.asarray(times) - self.t_eval, self.rate)


@dataclass(frozen=True)
class Broadcast:
    sender: str
    step: int
    t: float
    state: tuple[float, ...]
    """ξ of the sender at t, 12 values (see module docstring for frames)."""
    formation: dict[str, FormationEntry] = field(default_factory=dict)
    plan: bytes = b""
    """The sender's predicted positions, compactly: float32 offsets [m; NED] from ``state``'s
    position, 3 per point, the points ``plan_dt`` seconds apart starting at ``t``. Empty: no plan."""
    plan_dt: float = 0.0
    upcoming: dict[str, tuple[FormationEntry, ...]] = field(default_factory=dict)
    """Per agent, the formation segments still to come, by start time ``t_eval`` [s] (later than
    ``t``), relayed ahead of when they apply. Empty unless ``link.formation_ahead`` > 0."""
    kind: str = "broadcast"

    def plan_positions(self) -> np.ndarray:
        """Planned positions [m; NED], shape (n_points, 3); (0, 3) without a plan."""
        offsets = np.frombuffer(self.plan, dtype="<f4").astype(float).reshape(-1, 3)
        return np.asarray(self.state[:3]) + offsets


def pack_plan(positions: np.ndarray, origin: np.ndarray) -> bytes:
    """Encode planned positions [m; NED] (n, 3) as float32 offsets from ``origin``: 12 bytes a
    point, centimetre-exact within a few hundred metres."""
    return np.asarray(positions - origin, dtype="<f4").tobytes()


@dataclass(frozen=True)
class Command:
    sender: str
    step: int
    t: float
    reference: tuple[ReferenceSegment, ...]
    formation: tuple[FormationSegment, ...]
    kind: str = "command"


@dataclass(frozen=True)
class Tick:
    sender: str
    step: int
    t: float
    commands: int = 0
    stop: bool = False
    active: tuple[str, ...] = ()
    """The agents the coordinator counts as alive (their liveliness token is up): a step waits
    for these only, and a follower whose leader is not among them re-attaches up the chain."""
    kind: str = "tick"


@dataclass(frozen=True)
class Truth:
    sender: str
    step: int
    t: float
    state: tuple[float, ...]
    transmitted: bool = True
    """The sender also transmitted at this step (the emulator then waits for that broadcast too)."""
    finished_previous: bool = False
    """The sender had finished step − 1 when it sent this: in lockstep an agent sends step k+1's
    true state as soon as step k is done, and this says so in place of a ``Done`` of its own (one
    message fewer a vehicle and step, for the coordinator, the router and the recorder). On the
    wire only when true; absent, it is false."""
    kind: str = "truth"


@dataclass(frozen=True)
class Delivery:
    sender: str
    step: int
    t: float
    receiver: str
    items: tuple[tuple[str, bytes], ...]
    part: int = 0
    parts: int = 1
    """A step's deliveries to one agent that would not fit one message (``MAX_MESSAGE_BYTES``)
    go out as ``parts`` messages, this one number ``part`` (from 0), each with some of the items
    in order (``swarm.wire.deliveries``). On the wire only when ``parts`` > 1."""
    kind: str = "delivery"


@dataclass(frozen=True)
class Done:
    sender: str
    step: int
    t: float
    kind: str = "done"


@dataclass(frozen=True)
class Telemetry:
    sender: str
    step: int
    t: float
    row: dict[str, float | str]
    kind: str = "telemetry"


@dataclass(frozen=True)
class Stats:
    sender: str
    step: int
    t: float
    stats: dict[str, Any]
    """Counters a process reports when it ends: numbers, short strings, nested maps (depth ≤ 3,
    at most ``MAX_STATS_ENTRIES`` a map)."""
    part: int = 0
    parts: int = 1
    """Counters too many for one message (a large team's link counters) go out as ``parts``
    messages, each with some of the entries (``swarm.wire.parts``). On the wire only when
    ``parts`` > 1."""
    kind: str = "stats"


Message = Broadcast | Command
RuntimeMessage = Broadcast | Command | Tick | Truth | Delivery | Done | Telemetry | Stats
MAX_DELIVERY_ITEMS = 256
MAX_TELEMETRY_FIELDS = 128
MAX_STATS_ENTRIES = 1024
MAX_PARTS = 256
"""The most parts a delivery or a process's counters are split into."""


class _Segments(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    reference: list[ReferenceSegment]
    formation: list[FormationSegment]


def encode(message: RuntimeMessage) -> bytes:
    header = {
        "v": SCHEMA_VERSION,
        "kind": message.kind,
        "sender": message.sender,
        "step": message.step,
        "t": message.t,
    }
    if isinstance(message, Broadcast):
        body = {
            "state": list(message.state),
            "formation": {k: [list(e.a), list(e.rate), e.t_eval] for k, e in message.formation.items()},
        }
        if message.plan:
            body["plan"] = [message.plan, message.plan_dt]
        if message.upcoming:
            body["upcoming"] = {
                k: [[list(e.a), list(e.rate), e.t_eval] for e in entries]
                for k, entries in message.upcoming.items()
            }
    elif isinstance(message, Command):
        body = {
            "reference": [s.model_dump() for s in message.reference],
            "formation": [s.model_dump() for s in message.formation],
        }
    elif isinstance(message, Tick):
        body = {"commands": message.commands, "stop": message.stop, "active": list(message.active)}
    elif isinstance(message, Truth):
        body = {"state": list(message.state), "transmitted": message.transmitted}
        if message.finished_previous:
            body["finished_previous"] = True
    elif isinstance(message, Delivery):
        body = {
            "receiver": message.receiver,
            "items": [[sender, payload] for sender, payload in message.items],
        }
        if message.parts > 1:
            body["part"] = [message.part, message.parts]
    elif isinstance(message, Done):
        body = {}
    elif isinstance(message, Stats):
        body = {"stats": message.stats}
        if message.parts > 1:
            body["part"] = [message.part, message.parts]
    else:
        body = {"row": dict(message.row)}
    return msgpack.packb({**header, **body}, use_bin_type=True)


_NUMBER_TYPES = (float, int)
"""Exact types a number may have on the wire; ``bool`` (a subclass of int) is not one."""
_NUMBER_TYPE_SET = frozenset(_NUMBER_TYPES)


def _float(value: Any, name: str, entry: str | None = None) -> float:
    """``entry``: the formation entry the number belongs to (named as formation[entry].name)."""
    if type(value) not in _NUMBER_TYPES:
        raise WireError(f"{_name(name, entry)}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise WireError(f"{_name(name, entry)}: not finite")
    return value


def _name(name: str, entry: str | None) -> str:
    return name if entry is None else f"formation[{entry}].{name}"


def _floats(value: Any, length: int, name: str, entry: str | None = None) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != length:
        raise WireError(f"{_name(name, entry)}: expected {length} numbers")
    # The common case checked in bulk (a vehicle decodes thousands of numbers a step in a large
    # team); any failure is found again element by element, for the message naming it.
    if set(map(type, value)) <= _NUMBER_TYPE_SET:
        floats = tuple(map(float, value))
        if all(map(math.isfinite, floats)):
            return floats
    return tuple(_float(v, f"{name}[{i}]", entry) for i, v in enumerate(value))


def _identifier(value: Any, name: str) -> str:
    if not isinstance(value, str) or not _ID.match(value):
        raise WireError(f"{name}: expected an id matching {AGENT_ID_PATTERN}")
    return value


def _fields(data: dict, kind: str, body: set[str]) -> None:
    expected = {"v", "kind", "sender", "step", "t"} | body
    if set(data) != expected:
        raise WireError(f"{kind} fields {sorted(data)}, expected {sorted(expected)}")


def _count(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise WireError(f"{name}: expected a non-negative integer")
    return value


def decode(payload: bytes) -> RuntimeMessage:
    """Parse and validate one message; raise WireError if it is not a valid one."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise WireError("payload is not bytes")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise WireError(f"message of {len(payload)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for corrupt input
        raise WireError(f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(data, dict):
        raise WireError("message is not a map")
    version = data.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise WireError(f"schema version {data.get('v')!r}, expected {SCHEMA_VERSION}")
    kind = data.get("kind")
    sender = _identifier(data.get("sender"), "sender")
    step = _count(data.get("step"), "step")
    t = _float(data.get("t"), "t")
    if kind == "broadcast":
        expected = {"v", "kind", "sender", "step", "t", "state", "formation"}
        if set(data) - {"plan", "upcoming"} != expected:
            raise WireError(
                f"broadcast fields {sorted(data)}, expected {sorted(expected)} (+ plan, upcoming)"
            )
        plan, plan_dt = b"", 0.0
        if "plan" in data:
            raw = data["plan"]
            if not isinstance(raw, list) or len(raw) != 2 or not isinstance(raw[0], bytes):
                raise WireError("plan: expected [float32 bytes, dt]")
            plan, plan_dt = raw[0], _float(raw[1], "plan.dt")
            if len(plan) % 12 or not 0 < len(plan) <= 12 * MAX_PLAN_POINTS or plan_dt <= 0:
                raise WireError("plan: expected 1-64 points of 3 float32 and dt > 0")
            if not np.all(np.isfinite(np.frombuffer(plan, dtype="<f4"))):
                raise WireError("plan: not finite")
        formation_raw = data["formation"]
        if not isinstance(formation_raw, dict) or len(formation_raw) > MAX_FORMATION_ENTRIES:
            raise WireError("formation: expected a map of at most 64 entries")
        formation = _formation(formation_raw)
        upcoming = _upcoming(data.get("upcoming", {}))
        return Broadcast(
            sender, step, t, _floats(data["state"], 12, "state"), formation, plan, plan_dt, upcoming
        )
    if kind == "command":
        expected = {"v", "kind", "sender", "step", "t", "reference", "formation"}
        if set(data) != expected:
            raise WireError(f"command fields {sorted(data)}, expected {sorted(expected)}")
        for key in ("reference", "formation"):
            if not isinstance(data[key], list) or len(data[key]) > MAX_SEGMENTS:
                raise WireError(f"{key}: expected a list of at most {MAX_SEGMENTS} segments")
        try:
            segments = _Segments(reference=data["reference"], formation=data["formation"])
        except ValidationError as exc:
            raise WireError(f"command segments invalid: {exc.errors()[0]['msg']}") from None
        if not segments.reference:
            raise WireError("command: empty reference")
        return Command(sender, step, t, tuple(segments.reference), tuple(segments.formation))
    if kind == "tick":
        _fields(data, kind, {"commands", "stop", "active"})
        if not isinstance(data["stop"], bool):
            raise WireError("stop: expected a boolean")
        if not isinstance(data["active"], list) or len(data["active"]) > MAX_FORMATION_ENTRIES:
            raise WireError(f"active: expected a list of at most {MAX_FORMATION_ENTRIES} ids")
        active = tuple(_identifier(a, f"active[{i}]") for i, a in enumerate(data["active"]))
        return Tick(sender, step, t, _count(data["commands"], "commands"), data["stop"], active)
    if kind == "truth":
        _fields(data, kind, {"state", "transmitted"} | ({"finished_previous"} & set(data)))
        if not isinstance(data["transmitted"], bool):
            raise WireError("transmitted: expected a boolean")
        finished = data.get("finished_previous", False)
        if finished is not True and "finished_previous" in data:
            raise WireError("finished_previous: expected true, or no such field")
        if finished and step == 0:
            raise WireError("finished_previous: step 0 follows no step")
        return Truth(sender, step, t, _floats(data["state"], 12, "state"), data["transmitted"], finished)
    if kind == "delivery":
        _fields(data, kind, {"receiver", "items"} | ({"part"} & set(data)))
        receiver = _identifier(data["receiver"], "receiver")
        part, parts = _part(data)
        items_raw = data["items"]
        if not isinstance(items_raw, list) or len(items_raw) > MAX_DELIVERY_ITEMS:
            raise WireError(f"items: expected a list of at most {MAX_DELIVERY_ITEMS}")
        items = []
        for i, item in enumerate(items_raw):
            if not isinstance(item, list) or len(item) != 2 or not isinstance(item[1], bytes):
                raise WireError(f"items[{i}]: expected [sender, payload bytes]")
            items.append((_identifier(item[0], f"items[{i}].sender"), item[1]))
        return Delivery(sender, step, t, receiver, tuple(items), part, parts)
    if kind == "done":
        _fields(data, kind, set())
        return Done(sender, step, t)
    if kind == "telemetry":
        _fields(data, kind, {"row"})
        row_raw = data["row"]
        if not isinstance(row_raw, dict) or len(row_raw) > MAX_TELEMETRY_FIELDS:
            raise WireError("row: expected a map of at most 128 fields")
        row: dict[str, float | str] = {}
        for key, value in row_raw.items():
            if not isinstance(key, str) or len(key) > 64:
                raise WireError("row: keys must be short strings")
            if isinstance(value, str) and len(value) <= 128:
                row[key] = value
            elif isinstance(value, int | float) and not isinstance(value, bool):
                row[key] = float(value)  # NaN allowed: e.g. no leader message age for the head
            else:
                raise WireError(f"row[{key}]: expected a number or a short string")
        return Telemetry(sender, step, t, row)
    if kind == "stats":
        _fields(data, kind, {"stats"} | ({"part"} & set(data)))
        return Stats(sender, step, t, _stats_tree(data["stats"], depth=3), *_part(data))
    raise WireError(f"unknown kind {kind!r}")


def _part(data: dict) -> tuple[int, int]:
    """``(part, parts)`` of a message split into parts (``part`` = [part, parts] on the wire);
    (0, 1) for a whole one."""
    if "part" not in data:
        return 0, 1
    raw = data["part"]
    if not isinstance(raw, list) or len(raw) != 2:
        raise WireError("part: expected [part, parts]")
    part, parts = _count(raw[0], "part"), _count(raw[1], "parts")
    if not 1 < parts <= MAX_PARTS or part >= parts:
        raise WireError(f"part: expected 0 <= part < parts, 1 < parts <= {MAX_PARTS}")
    return part, parts


def _formation(raw: dict) -> dict[str, FormationEntry]:
    """The relayed formation entries, ``{agent: [a (6), rate (6), t_eval]}``. A broadcast in a
    long chain relays dozens of entries and every vehicle in range decodes it, so the numbers of
    all entries are checked in one pass; on any failure the entries are checked again one by
    one, for the message naming the first bad number."""
    entries = list(raw.items())
    flat: list[Any] = []
    for key, entry in entries:
        if type(key) is not str or type(entry) is not list or len(entry) != 3:
            break
        a, rate, t_eval = entry
        if type(a) is not list or type(rate) is not list or len(a) != 6 or len(rate) != 6:
            break
        flat += a
        flat += rate
        flat.append(t_eval)
    else:
        if all(map(_ID.match, raw)) and set(map(type, flat)) <= _NUMBER_TYPE_SET:
            numbers = list(map(float, flat))
            if all(map(math.isfinite, numbers)):
                return {
                    key: FormationEntry(
                        tuple(numbers[i : i + 6]), tuple(numbers[i + 6 : i + 12]), numbers[i + 12]
                    )
                    for key, i in zip(raw, range(0, len(numbers), 13), strict=True)
                }
    formation = {}
    for key, entry in entries:
        _identifier(key, "formation key")
        if not isinstance(entry, list | tuple) or len(entry) != 3:
            raise WireError(f"formation[{key}]: expected [a, rate, t_eval]")
        a, rate, t_eval = entry
        formation[key] = FormationEntry(
            _floats(a, 6, "a", key), _floats(rate, 6, "rate", key), _float(t_eval, "t", key)
        )
    return formation


def _upcoming(raw: Any) -> dict[str, tuple[FormationEntry, ...]]:
    """The segments relayed ahead, ``{agent: [[a (6), rate (6), t_eval], ...]}``: at most
    ``MAX_FORMATION_ENTRIES`` agents and ``MAX_UPCOMING`` segments each."""
    if not isinstance(raw, dict) or len(raw) > MAX_FORMATION_ENTRIES:
        raise WireError("upcoming: expected a map of at most 64 entries")
    upcoming = {}
    for key, entries in raw.items():
        _identifier(key, "upcoming key")
        if not isinstance(entries, list) or not 0 < len(entries) <= MAX_UPCOMING:
            raise WireError(f"upcoming[{key}]: expected a list of 1-{MAX_UPCOMING} entries")
        upcoming[key] = tuple(_formation({key: entry})[key] for entry in entries)
    return upcoming


def _stats_tree(value: Any, depth: int) -> dict[str, Any]:
    if not isinstance(value, dict) or len(value) > MAX_STATS_ENTRIES or depth <= 0:
        raise WireError(f"stats: expected a map (at most {MAX_STATS_ENTRIES} entries, depth 3)")
    tree: dict[str, Any] = {}
    for key, item in value.items():
        if not isinstance(key, str) or len(key) > 128:
            raise WireError("stats: keys must be short strings")
        tree[key] = _stats_value(item, key, depth)
    return tree


def _stats_value(item: Any, key: str, depth: int) -> Any:
    if isinstance(item, dict):
        return _stats_tree(item, depth - 1)
    if isinstance(item, list):
        if len(item) > 1024:
            raise WireError(f"stats[{key}]: a list of at most 1024 entries")
        return [_stats_value(entry, key, depth - 1) for entry in item]
    if isinstance(item, bool | int | float | str | type(None)):
        return item
    raise WireError(f"stats[{key}]: unsupported value")
