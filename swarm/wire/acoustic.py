"""The acoustic codec: what crosses the emulated acoustic channel, in modem-sized frames.

This module owns the bit layout of every acoustic message, defined once (``AcousticLayout``),
of fields in the semantics of Goby3's DCCL (``swarm.wire.fields``): each declared by a minimum,
a maximum and a resolution, which give its size, ceil(log2((max − min)/resolution + 1)) bits; a
value is sent as round((value − min)/resolution). Fields are packed most significant bit first,
each message padded to whole bytes. The runtime's own msgpack envelope (``swarm.wire.messages``) stays for
process traffic: ``PayloadCodec`` is what the channel's payloads are, msgpack or this.

Messages (a 2-bit kind first):

- ``state`` (≤ 16 B, every transmission): the sender's index in the team, the step modulo
  ``STEP_PERIOD`` (0.1 s steps: 102.4 s, far beyond any leader timeout; the receiver takes the
  latest step ≤ its own with that remainder), position over the mission's bounds, attitude,
  body velocities and rates (bounds from the controller's limits).
- ``formation`` (per relayed entry, only when it changes): the entry's agent, a sequence number
  modulo 8, its start step (modulo ``STEP_PERIOD``; the receiver takes the step nearest its own,
  within −512 … +511), A (6) at that step and dA/dt (6). The entry applies from its start step
  until the agent's next entry starts: the one in force at the sender's step, or one relayed
  ahead (``Broadcast.upcoming``). A changed entry is sent in ``formation_repeats``
  transmissions (repetition against loss); the receiver keeps per (sender, agent) a small
  schedule by start step (a newer sequence number replaces an entry of the same start).
- ``plan`` (``leader_prediction: plan``, when it fits): the point spacing in steps, the number
  of points, and each point as a quantized offset from the previous decoded one (so the error
  does not accumulate along the plan).

A transmission carries the state, then the pending formation entries that fit (those sent the
fewest times first, then the earliest to start, then the agent farthest down the chain), then
the plan if it fits,
within ``ResolvedLink.transmission_bytes``. When the pending entries do not all fit beside the
state, every second transmission carries entries in the state's place.

Quantization seen by the controllers: a decoded position is within half its resolution (the
finest of ``POSITION_RESOLUTIONS_M`` that lets the state fit 16 B: 1 cm for the paper mission,
so 5 mm) of the truth, attitude within 0.01 rad, velocities within 5 mm/s, rates within
0.0125 rad/s, a plan point within 2.5 cm of the sender's plan, a formation offset within 1 cm
and its rate within 0.5 mm/s (1 cm over a 20 s segment). The range constraint's margin
(``range_margin_m``, 0.5 m) and the CBF radii carry these centimetres with room to spare; what
they must cover on a slow modem is the leader's motion over the age of information
(docs/link-model.md).

Out-of-range values clamp to the field's bound and are counted by field (``clamped``); a frame
that is not a valid message (wrong kind, sender or length) is refused and counted (``refused``).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from link_emulator.settings import ResolvedLink
from swarm.mission import Mission, reference_along
from swarm.wire.fields import Counted, Quantity, Reader, Writer, whole_bytes
from swarm.wire.messages import (
    FORMATION_LEAD_STEPS,
    Broadcast,
    FormationEntry,
    WireError,
    decode,
    encode,
    pack_plan,
)
from swarm.wire.schedule import briefed_entries

STEP_PERIOD = 1024
"""The state's and the formation entries' step stamps are sent modulo this [steps]."""
STATE_MAX_BYTES = 16
SEQUENCE_PERIOD = 8
KIND_BITS = 2
KIND_STATE, KIND_FORMATION, KIND_PLAN = 0, 1, 2
POSITION_RESOLUTIONS_M = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
"""Candidate position resolutions [m], finest first: the finest whose state message fits 16 B."""
PLAN_RESOLUTION_M = 0.05
BOUNDS_MARGIN_M = 5.0
"""Added to the mission's box on every side, for the head's tracking error [m]."""
MAX_PLAN_STRIDE = 63
MAX_PLAN_POINTS = 63


@dataclass(frozen=True)
class AcousticLayout:
    """Every field of every acoustic message, for one mission (bounds from the mission)."""

    team: tuple[str, ...]
    dt: float
    state: tuple[Quantity, ...]
    """x, y, z [m; NED], φ, θ, ψ [rad], u, v, w [m/s; body], p, q, r [rad/s; body]."""
    formation: tuple[Quantity, ...]
    """A: 3 offsets [m; NED], 3 angles [rad]; dA/dt: 3 [m/s], 3 [rad/s]."""
    plan_axis_bound_m: float
    """Largest per-axis step between decoded plan points the plan field holds [m] per step of
    spacing (speed bound × dt)."""

    @property
    def sender(self) -> Counted:
        return Counted("sender", max(2, len(self.team)))

    @property
    def stamp(self) -> Counted:
        return Counted("step", STEP_PERIOD)

    @property
    def state_bits(self) -> int:
        return KIND_BITS + self.sender.bits + self.stamp.bits + sum(q.bits for q in self.state)

    @property
    def state_bytes(self) -> int:
        return whole_bytes(self.state_bits)

    @property
    def formation_bytes(self) -> int:
        bits = KIND_BITS + self.sender.bits + 3 + self.stamp.bits + sum(q.bits for q in self.formation)
        return whole_bytes(bits)

    def plan_quantity(self, stride: int) -> Quantity:
        bound = self.plan_axis_bound_m * stride
        return Quantity("plan", -bound, bound, PLAN_RESOLUTION_M)

    def plan_bytes(self, stride: int, points: int) -> int:
        bits = KIND_BITS + 6 + 6 + 3 * points * self.plan_quantity(stride).bits
        return whole_bytes(bits)

    @property
    def position_resolution_m(self) -> float:
        return self.state[0].resolution


def mission_bounds(mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """The box every vehicle stays in [m; NED], (3,) each: the reference path over the mission and
    every starting position, widened by (n − 1)·d_c (a follower is at most that far from the
    head, link by link) plus ``BOUNDS_MARGIN_M`` for the head's own tracking error."""
    times = np.linspace(0.0, mission.duration_s, 201)
    poses = reference_along(list(mission.reference), times)[0]
    starts = np.array([v.initial_pose[:3] for v in mission.team], dtype=float)
    points = np.vstack([np.asarray(poses)[:, :3], starts])
    pad = (len(mission.team) - 1) * mission.communication_range_m + BOUNDS_MARGIN_M
    return points.min(axis=0) - pad, points.max(axis=0) + pad


def layout_for(mission: Mission) -> AcousticLayout:
    """The layout of ``mission``: the finest position resolution whose state fits 16 B."""
    spec = mission.controller
    low, high = mission_bounds(mission)
    v, w = spec.linear_speed_limit_m_s, spec.angular_speed_limit_rad_s
    attitude = spec.attitude_limit_rad
    rest = (
        Quantity("roll", -attitude, attitude, 0.02),
        Quantity("pitch", -attitude, attitude, 0.02),
        Quantity("yaw", -math.pi, math.pi, 0.01, wrap=True),
        *(Quantity(name, -v, v, 0.01) for name in ("u", "v", "w")),
        *(Quantity(name, -w, w, 0.025) for name in ("p", "q", "r")),
    )
    rate_bound = np.full(6, 0.01)
    for segment in mission.formation:
        for vector in segment.vectors.values():
            rate_bound = np.maximum(rate_bound, np.abs(np.asarray(vector.b, dtype=float)))
    d_c = mission.communication_range_m

    def symmetric(name: str, bound: float, resolution: float) -> Quantity:
        # ±bound widened to a whole number of resolutions: 0 is then a code. A formation entry
        # lives for a whole segment, and a rate that cannot be sent as 0 would carry its offset
        # off by the rate's error times the segment's length.
        edge = resolution * math.ceil(bound / resolution - 1e-9)
        return Quantity(name, -edge, edge, resolution)

    formation = (
        *(symmetric(f"a_{axis}", d_c, 0.02) for axis in "xyz"),
        *(symmetric(f"a_{angle}", math.pi, 0.02) for angle in ("roll", "pitch")),
        Quantity("a_yaw", -math.pi, math.pi, 0.02, wrap=True),
        *(symmetric(f"rate_{axis}", float(b), 0.001) for axis, b in zip("xyz", rate_bound[:3], strict=True)),
        *(
            symmetric(f"rate_{angle}", float(b), 0.004)
            for angle, b in zip(("roll", "pitch", "yaw"), rate_bound[3:], strict=True)
        ),
    )
    for resolution in POSITION_RESOLUTIONS_M:
        position = tuple(
            Quantity(axis, float(lo), float(lo) + resolution * math.ceil((hi - lo) / resolution), resolution)
            for axis, lo, hi in zip("xyz", low, high, strict=True)
        )
        layout = AcousticLayout(
            tuple(mission.chain_order()),
            mission.timing.control_dt_s,
            (*position, *rest),
            formation,
            # Per axis in NED each body speed adds up: at most √3·v per axis.
            math.sqrt(3.0) * v * mission.timing.control_dt_s,
        )
        if layout.state_bytes <= STATE_MAX_BYTES:
            return layout
    raise ValueError(f"the mission's bounds {low}..{high} m do not fit a {STATE_MAX_BYTES}-B state message")


def state_gap_cycles(mission: Mission, link: ResolvedLink) -> int:
    """Transmissions from one that carries a sender's state to the next that does: 2 where a
    formation entry does not fit beside the state (it then takes the state's place, in at most
    every second transmission: the M64), else 1 (and 1 for msgpack)."""
    if link.codec != "acoustic" or link.transmission_bytes is None:
        return 1
    layout = layout_for(mission)
    return 2 if layout.state_bytes + layout.formation_bytes > link.transmission_bytes else 1


def _unwrap_step(stamp: int, now_step: int) -> int:
    """The latest step ≤ ``now_step`` congruent to ``stamp`` modulo ``STEP_PERIOD``."""
    return now_step - ((now_step - stamp) % STEP_PERIOD)


def _unwrap_near(stamp: int, now_step: int) -> int:
    """The step in [now_step − 512, now_step + 511] congruent to ``stamp`` modulo
    ``STEP_PERIOD``: a formation entry's start, in the past or (relayed ahead) the future. The
    sender keeps it within ``FORMATION_LEAD_STEPS`` of its own step either way."""
    half = STEP_PERIOD // 2
    return now_step + ((stamp - now_step + half) % STEP_PERIOD) - half


@dataclass
class CodecCounters:
    clamped: Counter = field(default_factory=Counter)
    """Values out of their field's range, clamped to it, by field name."""
    refused: Counter = field(default_factory=Counter)
    """Frames refused at decoding, by reason."""
    frames_encoded: int = 0
    state_replaced: int = 0
    """Transmissions that carried formation entries in the state's place."""

    def as_dict(self) -> dict[str, object]:
        return {
            "clamped": dict(sorted(self.clamped.items())),
            "refused": dict(sorted(self.refused.items())),
            "frames_encoded": self.frames_encoded,
            "state_replaced": self.state_replaced,
        }


@dataclass
class _Pending:
    agent: str
    start: int
    """The control step the entry applies from."""
    entry: FormationEntry
    """The entry as the receivers will decode it (quantized, t_eval at ``start``)."""
    sequence: int
    repeats_left: int
    sends: int = 0


class AcousticCodec:
    """Encodes each sender's broadcasts into frames, decodes frames for one or more receivers.
    Stateful on both sides: the encoder remembers per sender which formation entries it has sent,
    the decoder per (receiver, sender) which entries it holds."""

    def __init__(self, mission: Mission, link: ResolvedLink) -> None:
        self.layout = layout_for(mission)
        self.capacity = link.transmission_bytes
        self.repeats = link.formation_repeats
        self.counters = CodecCounters()
        self._sent: dict[str, dict[str, list[_Pending]]] = {}
        """Per sender and agent, the entries the receivers hold (or will), by start step."""
        self._sequence: dict[tuple[str, str], int] = {}
        self._carried_state: dict[str, bool] = {}
        """Per sender, whether its last transmission carried its state."""
        self._held: dict[tuple[str, str], dict[str, dict[int, tuple[int, FormationEntry]]]] = {}
        """Per (receiver, sender) and agent: start step → (sequence, entry)."""
        # The surface briefing: what every vehicle was told before the dive, each relaying
        # sender counts as held by its receivers (sent, its repeats done), and sends no more.
        for sender in self.layout.team:
            for agent in mission.followers_below(sender):
                for entry in briefed_entries(mission, agent, link.formation_briefing):
                    start = round(entry.t_eval / self.layout.dt)
                    quantized, _ = self._quantized_entry(entry, start)
                    schedule = self._sent.setdefault(sender, {}).setdefault(agent, [])
                    sequence = len(schedule)
                    schedule.append(_Pending(agent, start, quantized, sequence, 0, self.repeats))
                    self._sequence[(sender, agent)] = sequence
        if self.capacity is not None and self.capacity < self.layout.state_bytes:
            raise ValueError(
                f"a {self.capacity}-B transmission cannot hold a {self.layout.state_bytes}-B state"
            )

    # ---- encoding ---------------------------------------------------------------------------
    def encode(self, message: Broadcast) -> bytes:
        """One transmission of ``message``'s sender (module docstring for what it carries)."""
        state = self._state_bytes(message)
        entries = self._formation_frames(message)
        plan = self._plan_bytes(message)
        capacity = self.capacity if self.capacity is not None else 1 << 30
        parts: list[bytes] = []
        room = capacity
        # An entry's first copy that does not fit beside the state takes the state's place, in at
        # most every second transmission: a follower cannot keep formation without its vector,
        # while a state a cycle older only ages. Repeats ride only where they fit: on the 32-B
        # FSK frame one entry rides beside every state; on the M64, whose 16 B hold a state or an
        # entry, never (a repeat there would cost the followers a leader state each).
        replace = (
            bool(entries)
            and entries[0][0].sends == 0
            and len(state) + len(entries[0][1]) > capacity
            and self._carried_state.get(message.sender, False)
        )
        self._carried_state[message.sender] = not replace
        if not replace:
            parts.append(state)
            room -= len(state)
        else:
            self.counters.state_replaced += 1
        for pending_entry, frame in entries:
            if len(frame) <= room:
                parts.append(frame)
                room -= len(frame)
                pending_entry.repeats_left -= 1
                pending_entry.sends += 1
        if plan and len(plan) <= room and not replace:
            parts.append(plan)
        self.counters.frames_encoded += 1
        return b"".join(parts)

    def _state_bytes(self, message: Broadcast) -> bytes:
        writer = Writer()
        writer.put(KIND_STATE, KIND_BITS)
        writer.put(self.layout.team.index(message.sender), self.layout.sender.bits)
        writer.put(message.step % STEP_PERIOD, self.layout.stamp.bits)
        for quantity, value in zip(self.layout.state, message.state, strict=True):
            writer.put(self._code(quantity, value), quantity.bits)
        return writer.bytes()

    def _code(self, quantity: Quantity, value: float) -> int:
        code, clamped = quantity.code(float(value))
        if clamped:
            self.counters.clamped[quantity.name] += 1
        return code

    def _quantized_entry(self, entry: FormationEntry, step: int) -> tuple[FormationEntry, list[int]]:
        """``entry`` as it will be decoded, evaluated at ``step``, and its codes."""
        t = step * self.layout.dt
        values = [*entry.value(t), *entry.rate]
        codes = [self._code(q, v) for q, v in zip(self.layout.formation, values, strict=True)]
        decoded = [q.value(c) for q, c in zip(self.layout.formation, codes, strict=True)]
        return FormationEntry(tuple(decoded[:6]), tuple(decoded[6:]), t), codes

    def _formation_frames(self, message: Broadcast) -> list[tuple[_Pending, bytes]]:
        """The frames of the entries still to send (the changed ones and those repeating), in
        the order they take the room: the fewest sends first (a first copy before a repeat), then
        the earliest start (the entry in force before one relayed ahead), then the agent farthest
        down the chain."""
        sent = self._sent.setdefault(message.sender, {})
        step = message.step
        offered: list[tuple[str, int, FormationEntry]] = [
            (agent, step, entry) for agent, entry in message.formation.items()
        ]
        for agent, entries in message.upcoming.items():
            offered += [(agent, round(entry.t_eval / self.layout.dt), entry) for entry in entries]
        for agent, start, entry in offered:
            schedule = sent.setdefault(agent, [])
            held = _in_force(schedule, start)
            if held is not None and _same(held.entry, entry, start * self.layout.dt, self.layout.formation):
                continue
            quantized, _ = self._quantized_entry(entry, start)
            key = (message.sender, agent)
            sequence = self._sequence.get(key, -1) + 1
            self._sequence[key] = sequence
            schedule[:] = [p for p in schedule if p.start != start]
            schedule.append(_Pending(agent, start, quantized, sequence % SEQUENCE_PERIOD, self.repeats))
            schedule.sort(key=lambda p: p.start)
        frames = []
        relayed = set(message.formation) | set(message.upcoming)
        for agent, schedule in sent.items():
            current = _in_force(schedule, step)
            # What no receiver's clock at or after this step uses any more is forgotten.
            if current is not None:
                schedule[:] = schedule[schedule.index(current) :]
            if agent not in relayed:
                continue
            for pending in schedule:
                if pending.repeats_left <= 0:
                    continue
                # A stamp stays within FORMATION_LEAD_STEPS of the sender's step (the receiver
                # resolves it near its own): an entry in force for longer is re-stamped, on its line.
                stamp = max(pending.start, step - FORMATION_LEAD_STEPS)
                _, codes = self._quantized_entry(pending.entry, stamp)
                writer = Writer()
                writer.put(KIND_FORMATION, KIND_BITS)
                writer.put(self.layout.team.index(agent), self.layout.sender.bits)
                writer.put(pending.sequence, 3)
                writer.put(stamp % STEP_PERIOD, self.layout.stamp.bits)
                for quantity, code in zip(self.layout.formation, codes, strict=True):
                    writer.put(code, quantity.bits)
                frames.append((pending, writer.bytes()))
        # Among equals, the agent farthest down the chain first: its entry has the most hops to go.
        frames.sort(key=lambda item: (item[0].sends, item[0].start, -self.layout.team.index(item[0].agent)))
        return frames

    def _plan_bytes(self, message: Broadcast) -> bytes:
        if not message.plan:
            return b""
        stride = max(1, round(message.plan_dt / self.layout.dt))
        points = message.plan_positions()
        if stride > MAX_PLAN_STRIDE or len(points) > MAX_PLAN_POINTS:
            self.counters.refused["plan too long"] += 1
            return b""
        quantity = self.layout.plan_quantity(stride)
        writer = Writer()
        writer.put(KIND_PLAN, KIND_BITS)
        writer.put(stride, 6)
        writer.put(len(points), 6)
        previous = self._decoded_position(message)
        for point in points:
            decoded = []
            for axis in range(3):
                code = self._code(quantity, float(point[axis] - previous[axis]))
                writer.put(code, quantity.bits)
                decoded.append(previous[axis] + quantity.value(code))
            previous = np.array(decoded)
        return writer.bytes()

    def _decoded_position(self, message: Broadcast) -> np.ndarray:
        return np.array(
            [
                q.value(q.code(float(v))[0])
                for q, v in zip(self.layout.state[:3], message.state[:3], strict=True)
            ]
        )

    # ---- decoding ---------------------------------------------------------------------------
    def decode(self, receiver: str, sender: str, payload: bytes, now_step: int) -> Broadcast | None:
        """The broadcast ``receiver`` makes of one transmission of ``sender`` at its step
        ``now_step``: the quantized state, every formation entry it holds from ``sender``, the
        plan. None if the transmission carried no state (its entries are kept, and come with the
        next state) or was refused."""
        layout = self.layout
        reader = Reader(bytes(payload))
        held = self._held.setdefault((receiver, sender), {})
        state = None
        step = None
        plan, plan_dt = b"", 0.0
        try:
            while reader.left >= 8:
                kind = reader.get(KIND_BITS)
                if kind == KIND_STATE:
                    index = reader.get(layout.sender.bits)
                    if index >= len(layout.team) or layout.team[index] != sender:
                        raise WireError("state of another sender")
                    step = _unwrap_step(reader.get(layout.stamp.bits), now_step)
                    state = tuple(q.value(reader.get(q.bits)) for q in layout.state)
                elif kind == KIND_FORMATION:
                    index = reader.get(layout.sender.bits)
                    if index >= len(layout.team):
                        raise WireError("formation entry for an unknown agent")
                    sequence = reader.get(3)
                    entry_step = _unwrap_near(reader.get(layout.stamp.bits), now_step)
                    values = [q.value(reader.get(q.bits)) for q in layout.formation]
                    schedule = held.setdefault(layout.team[index], {})
                    last = schedule.get(entry_step)
                    if last is None or 0 < (sequence - last[0]) % SEQUENCE_PERIOD < SEQUENCE_PERIOD // 2:
                        entry = FormationEntry(tuple(values[:6]), tuple(values[6:]), entry_step * layout.dt)
                        schedule[entry_step] = (sequence, entry)
                elif kind == KIND_PLAN:
                    if state is None:
                        raise WireError("plan before state")
                    stride, count = reader.get(6), reader.get(6)
                    if stride == 0 or count < 2:
                        raise WireError("empty plan")
                    quantity = layout.plan_quantity(stride)
                    previous = np.asarray(state[:3])
                    points = []
                    for _ in range(count):
                        previous = previous + np.array(
                            [quantity.value(reader.get(quantity.bits)) for _ in range(3)]
                        )
                        points.append(previous)
                    plan, plan_dt = pack_plan(np.array(points), np.asarray(state[:3])), stride * layout.dt
                else:
                    raise WireError(f"unknown message kind {kind}")
                reader.align()
        except WireError as exc:
            self.counters.refused[str(exc)] += 1
            return None
        if state is None or step is None:
            return None
        for schedule in held.values():
            # Keep the entry in force at the state's step and those to come.
            past = [start for start in schedule if start <= step]
            for start in past:
                if start != max(past):
                    del schedule[start]
        formation, upcoming = {}, {}
        for agent, schedule in held.items():
            starts = sorted(schedule)
            now = [start for start in starts if start <= step]
            if now:
                formation[agent] = schedule[now[-1]][1]
            ahead = tuple(schedule[start][1] for start in starts if start > step)
            if ahead:
                upcoming[agent] = ahead
        return Broadcast(sender, step, step * layout.dt, state, formation, plan, plan_dt, upcoming)


def _in_force(schedule: list[_Pending], step: int) -> _Pending | None:
    """The entry of ``schedule`` (sorted by start) in force at ``step``: the latest started."""
    current = None
    for pending in schedule:
        if pending.start > step:
            break
        current = pending
    return current


def _same(sent: FormationEntry, entry: FormationEntry, t: float, quantities: Sequence[Quantity]) -> bool:
    """Whether ``entry`` is what ``sent`` (as decoded) already says at time ``t``, to within one
    resolution of each field."""
    new = [*entry.value(t), *entry.rate]
    old = [*sent.value(t), *sent.rate]
    for q, a, b in zip(quantities, new, old, strict=True):
        difference = a - b
        if q.wrap:
            span = q.maximum - q.minimum
            difference = (difference + span / 2) % span - span / 2
        if abs(difference) > q.resolution:
            return False
    return True


class PayloadCodec:
    """What a channel payload is, for both drivers: the runtime's msgpack broadcast, or the
    acoustic codec's frames. ``encode`` on the sending side; ``decode`` per receiver."""

    def __init__(self, mission: Mission) -> None:
        link = mission.link.resolve()
        self.acoustic = AcousticCodec(mission, link) if link.codec == "acoustic" else None

    def encode(self, message: Broadcast) -> bytes:
        if self.acoustic is None:
            return encode(message)
        return self.acoustic.encode(message)

    def decode(self, receiver: str, sender: str, payload: bytes, now_step: int) -> Broadcast | None:
        """The broadcast in ``payload`` from ``sender``; None if there is none to act on. Raises
        ``WireError`` for a msgpack payload that is not a valid message."""
        if self.acoustic is None:
            message = decode(payload)
            if not isinstance(message, Broadcast):
                raise WireError(f"a {message.kind} on the acoustic channel")
            return message
        return self.acoustic.decode(receiver, sender, payload, now_step)

    def stats(self) -> dict[str, object]:
        return {} if self.acoustic is None else self.acoustic.counters.as_dict()
