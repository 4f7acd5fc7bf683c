"""The acoustic channel, pure and seeded: who hears a transmission, and when.

This module owns the channel's behaviour: the range gate, the loss draws, air time and the
sender's transmit queue, the arrival schedule, and the per-link counters. The link's numbers come
from ``link_emulator.settings.LinkSettings`` (resolved presets); the link-budget physics of the
``acoustic`` preset from ``link_emulator.acoustics``. The same object serves the single-process
simulation and the link-emulator process; it has no clock, network or threads of its own: the
caller says what time it is.

Acoustic is a broadcast medium: each transmission is offered to every other vehicle, and the
channel decides per receiver. Per (sender, receiver) pair, in this order:

1. ``sent`` is counted;
2. a transmission the sender's full transmit queue cannot take is dropped (``dropped_queue``);
3. beyond d_c it is dropped (``dropped_range``; the paper's proximity graph, eq. 3);
4. it is lost with probability 1 − (1 − p(d))·(1 − PER(SNR))·(1 − p_GE) (``dropped_loss``): the
   distance law, the SNR-derived packet error rate (``acoustic`` preset) and the Gilbert-Elliott
   state of the link, as independent causes, each 0 when not enabled;
5. otherwise it arrives at t_start + air time + d/c + fixed latency + jitter, where t_start =
   max(t, the end of the sender's previous transmission) — under a MAC (``link_emulator.mac``)
   the sender's first slot start at or after that — and air time = (8·bytes + header)/R, or with
   fixed frames, frames·(8·frame_bytes + header)/R. The air time is per transmission (one
   broadcast, heard by all), not per receiver;
6. on a shared medium (``shared_medium``), when it is due: lost if the receiver was itself
   transmitting while it came in (``dropped_half_duplex``: a half-duplex modem is deaf while it
   sends), else if another reception overlapped it at that receiver (``dropped_collision``: both
   are lost). Every transmission within d_c interferes, whether or not its own loss draw lost it;
   beyond d_c none does (d_c is where a signal falls below detection). There is no capture: within
   a team's d_c the received levels differ by a few dB (spreading over 1-20 m), short of the
   ~10 dB SINR a single-carrier modem needs to decode the stronger of two overlapping frames,
   so overlap means loss, the conservative choice. A reception interval at a receiver is
   [t_start + d/c, t_start + d/c + air time]. A reception is decided once due, when every
   transmission that could overlap it has been offered (in lockstep; in real time, one offered
   after the reception it would hit was delivered cannot reach back).

Time: ``transmit(t, ...)`` offers what is sent at mission time t [s]; ``due(t)`` returns what has
arrived by t. The caller's times should not go back; a transmission offered late (its t before
that of an earlier ``due``, as can happen in real-time mode) is still scheduled from its own t,
and whatever of it is already overdue comes with the next ``due``. In lockstep at step k (time
t_k) the caller does ``transmit(t_k, ...)`` then ``due(t_k)`` (or ``deliver(..., t=t_k)``): with
the ideal preset a transmission arrives at t_k and is returned in the same step; one arriving in
(t_k, t_{k+1}] is returned at step k+1. On a link with delays nothing arrives within
``MIN_DELAY_S`` of its sending, so ``due(t_k)`` is the same before or after ``transmit(t_k, ...)``.

Randomness: one ``numpy.random.Generator`` seeded from ``seed``. Every (transmission, receiver)
pair consumes exactly three uniforms, whether or not it needs them (Gilbert-Elliott transition,
loss, jitter), taken in sorted sender order, then payload order, then sorted receiver order. The
outcome therefore depends on the inputs and the seed only, not on dict order, and the same seed
gives the same draws to the same pair under different link settings (common random numbers).
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from link_emulator.acoustics import per_from_snr, snr_db
from link_emulator.mac import MacSchedule, mac_schedule
from link_emulator.settings import LinkSettings, ResolvedLink

if TYPE_CHECKING:
    from swarm.mission import Mission

TIME_TOLERANCE_S = 1e-9
"""Arrivals up to this much after the asked time count as due [s]; a transmission waits in the
sender's queue only if it starts more than this after its send time [s]."""
MIN_DELAY_S = 2 * TIME_TOLERANCE_S
"""On a link with delays, no packet arrives sooner than this after it was sent [s]: so nothing
sent at step k is ever due at step k, and step k's deliveries are fixed once the transmissions
of step k−1 are in (the link emulator delivers a step ahead on that). It only ever binds for two
vehicles within 3 µm of each other on a propagation-only link."""

Payloads = bytes | bytearray | memoryview | Sequence[bytes]
"""What one sender transmits in one call: one payload, or several sent back to back in order."""


@dataclass
class LinkCounters:
    """What happened on one directed link "sender->receiver". Every transmission offered on it is
    counted in ``sent`` and, once decided, in exactly one of delivered / dropped_* (the rest are
    still in flight)."""

    sent: int = 0
    delivered: int = 0
    dropped_range: int = 0
    dropped_loss: int = 0
    dropped_queue: int = 0
    dropped_outage: int = 0
    """Offered while the link was cut (a ``link-down`` fault)."""
    dropped_collision: int = 0
    """Lost at the receiver to another reception overlapping it (shared medium)."""
    dropped_half_duplex: int = 0
    """Lost because the receiver was transmitting while it came in (shared medium)."""
    frames_sent: int = 0
    """Modem frames of the transmissions offered on this link."""
    frames_delivered: int = 0
    bits_on_air: int = 0
    """Bits the sender put on the air for the transmissions offered on this link [bit]: not those
    its full transmit queue dropped."""
    delay_sum_s: float = 0.0
    """Sum over delivered packets of arrival − send time [s]."""
    delay_max_s: float = 0.0
    """Largest arrival − send time of a delivered packet [s]."""
    distance_sum_m: float = 0.0
    """Sum over delivered packets of the sender-receiver distance at sending [m]."""
    bytes_delivered: int = 0

    def as_dict(self) -> dict[str, float | int]:
        mean = self.delay_sum_s / self.delivered if self.delivered else 0.0
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped_range": self.dropped_range,
            "dropped_loss": self.dropped_loss,
            "dropped_queue": self.dropped_queue,
            "dropped_outage": self.dropped_outage,
            "dropped_collision": self.dropped_collision,
            "dropped_half_duplex": self.dropped_half_duplex,
            "frames_sent": self.frames_sent,
            "frames_delivered": self.frames_delivered,
            "bits_on_air": self.bits_on_air,
            "mean_delay_s": mean,
            "max_delay_s": self.delay_max_s,
            "mean_distance_m": self.distance_sum_m / self.delivered if self.delivered else 0.0,
            "mean_payload_bytes": self.bytes_delivered / self.delivered if self.delivered else 0.0,
        }


class AcousticChannel:
    """The channel between vehicles: ``transmit`` offers, ``due`` delivers (module docstring)."""

    def __init__(
        self,
        settings: LinkSettings | None = None,
        range_m: float = 20.0,
        seed: int = 0,
        outages: Sequence[tuple[str, str, float, float]] = (),
        order: Sequence[str] | None = None,
    ) -> None:
        """``settings``: the link (None: the ideal preset); ``range_m``: d_c [m]; ``seed``: of the
        channel's random generator (the mission seed, or one derived from it); ``outages``: (a, b,
        start [s], end [s]): the link between a and b carries nothing, either way, from start to
        end; ``order``: the team in chain order, which a MAC's schedule needs (else no MAC)."""
        self.outages = [(frozenset((a, b)), float(start), float(end)) for a, b, start, end in outages]
        if not range_m > 0.0:
            raise ValueError(f"range_m must be positive, got {range_m}")
        self.settings = settings if settings is not None else LinkSettings()
        self.link: ResolvedLink = self.settings.resolve()
        self.range_m = float(range_m)
        self.seed = seed
        self.counters: dict[str, LinkCounters] = {}
        """Per directed link, keyed "sender->receiver"."""
        self._rng = np.random.default_rng(seed)
        self._now = -np.inf
        self._receivers: set[str] = set()
        self._scheduled: dict[str, list[tuple[float, str, int, float, bytes]]] = {}
        """Per receiver, a heap of (arrival [s], sender, schedule number, send time [s], payload)."""
        self._sequence = 0
        self._busy_until: dict[str, float] = {}
        """Per sender, when its last accepted transmission leaves the air [s]."""
        self._waiting: dict[str, deque[float]] = {}
        """Per sender, start times [s] of accepted transmissions not yet on the air, ascending."""
        self._bad_state: dict[str, bool] = {}
        """Per directed link, whether its Gilbert-Elliott chain is in the bad state."""
        self.schedule: MacSchedule | None = (
            None if order is None else mac_schedule(self.link, order, self.range_m, seed)
        )
        self._on_air: dict[str, list[tuple[float, float, int | None]]] = {}
        """Shared medium: per receiver, (start, end [s], reception number or None if it will not
        be delivered anyway) of every reception within d_c that can still overlap a new one."""
        self._sending: dict[str, list[tuple[float, float]]] = {}
        """Shared medium: per vehicle, (start, end [s]) of its own transmissions still relevant."""
        self._collided: set[int] = set()
        self._deafened: set[int] = set()

    @classmethod
    def for_mission(cls, mission: Mission) -> AcousticChannel:
        """The channel of ``mission``: its link, d_c, seed, link outages and MAC schedule."""
        return cls(
            mission.link,
            mission.communication_range_m,
            mission.seed,
            mission.link_outages(),
            mission.chain_order(),
        )

    # ---- the interface ------------------------------------------------------------------------
    def transmit(
        self, t: float, transmissions: Mapping[str, Payloads], positions: Mapping[str, np.ndarray]
    ) -> None:
        """Offer what each sender transmits at mission time ``t`` [s] to every other vehicle in
        ``positions`` (true positions at t [m; NED]). A value of ``transmissions`` is one payload
        or a sequence of payloads sent back to back. A transmission offered late (real time: it
        reached the emulator after the channel's clock had moved on) is scheduled from its own
        send time; whatever is already overdue then comes with the next ``due``."""
        if not np.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        if t >= self._now:
            self._advance(t)
        receivers = sorted(positions)
        self._receivers.update(receivers)
        points = np.array([np.asarray(positions[vid], dtype=float) for vid in receivers])
        index = {vid: i for i, vid in enumerate(receivers)}
        plan: list[tuple[str, list[bytes]]] = []
        for sender in sorted(transmissions):
            if sender not in index:
                raise ValueError(f"sender {sender!r} has no position (positions of: {receivers})")
            plan.append((sender, _as_payloads(transmissions[sender])))
        n_pairs = sum(len(payloads) for _, payloads in plan) * (len(receivers) - 1)
        draws = self._rng.random((n_pairs, 3))
        row = 0
        outages = bool(self.outages)
        shared = self.link.shared_medium
        for sender, payloads in plan:
            # Every receiver's distance from this sender at once [m]: in a large team the pairs
            # are hundreds a step, and this is the emulator's share of the lockstep step.
            distances = np.sqrt(np.square(points - points[index[sender]]).sum(axis=1)).tolist()
            for payload in payloads:
                start, air, accepted = self._enqueue(sender, t, len(payload))
                frames = self.link.frames(len(payload))
                bits = self.link.packet_bits(len(payload))
                if accepted and shared:
                    self._start_sending(sender, start, start + air)
                for receiver, distance in zip(receivers, distances, strict=True):
                    if receiver == sender:
                        continue
                    u_state, u_loss, u_jitter = draws[row]
                    row += 1
                    key = f"{sender}->{receiver}"
                    link = self.counters.get(key)
                    if link is None:
                        link = self.counters[key] = LinkCounters()
                    link.sent += 1
                    link.frames_sent += frames
                    if not accepted:
                        link.dropped_queue += 1
                        continue
                    link.bits_on_air += bits  # a packet dropped at the full queue never left
                    if outages and self.link_down(sender, receiver, t):
                        link.dropped_outage += 1
                        continue
                    if distance > self.range_m:
                        link.dropped_range += 1
                        continue
                    reception = self._sequence
                    self._sequence += 1
                    lost = u_loss < self._loss_probability(key, distance, len(payload), float(u_state))
                    if shared:
                        # A frame lost to its own loss draw still occupies the receiver.
                        heard_from = start + self.link.propagation_s(distance)
                        self._receive_on_air(receiver, heard_from, heard_from + air, reception, not lost)
                    if lost:
                        link.dropped_loss += 1
                        continue
                    arrival = (
                        start
                        + air
                        + self.link.propagation_s(distance)
                        + self.link.fixed_latency_s
                        + float(u_jitter) * self.link.jitter_s
                    )
                    if self.link.has_delay:
                        arrival = max(arrival, t + MIN_DELAY_S)
                    heap = self._scheduled.setdefault(receiver, [])
                    heapq.heappush(heap, (arrival, sender, reception, t, distance, payload))

    def link_down(self, a: str, b: str, t: float) -> bool:
        """Whether the link between a and b is cut at mission time t [s]."""
        pair = frozenset((a, b))
        return any(pair == cut and start - 1e-9 <= t < end - 1e-9 for cut, start, end in self.outages)

    def due(self, t: float) -> dict[str, list[tuple[str, bytes]]]:
        """Everything arrived by mission time ``t`` [s] (within ``TIME_TOLERANCE_S``), per receiver
        as (sender, payload) in order of arrival (ties: sender id, then schedule order). Every
        receiver ever seen in ``positions`` has an entry, empty if nothing is due."""
        self._advance(t)
        inbox: dict[str, list[tuple[str, bytes]]] = {receiver: [] for receiver in sorted(self._receivers)}
        for receiver, heap in self._scheduled.items():
            while heap and heap[0][0] <= t + TIME_TOLERANCE_S:
                arrival, sender, reception, sent_at, distance, payload = heapq.heappop(heap)
                link = self.counters[f"{sender}->{receiver}"]
                if reception in self._deafened:
                    self._deafened.discard(reception)
                    self._collided.discard(reception)
                    link.dropped_half_duplex += 1
                    continue
                if reception in self._collided:
                    self._collided.discard(reception)
                    link.dropped_collision += 1
                    continue
                link.frames_delivered += self.link.frames(len(payload))
                delay = arrival - sent_at
                link.delivered += 1
                link.delay_sum_s += delay
                link.distance_sum_m += distance
                link.bytes_delivered += len(payload)
                link.delay_max_s = max(link.delay_max_s, delay)
                inbox[receiver].append((sender, payload))
        return inbox

    def deliver(
        self,
        transmissions: Mapping[str, Payloads],
        positions: Mapping[str, np.ndarray],
        t: float | None = None,
    ) -> dict[str, list[tuple[str, bytes]]]:
        """``transmit(t, ...)`` then ``due(t)``: one lockstep step. ``t`` [s] may be left out only
        on a link without delays (the ideal preset), where time does not matter."""
        if t is None:
            if self.link.has_delay:
                raise ValueError(
                    f"the {self.link.preset!r} link has delays: pass the mission time t [s] to deliver()"
                )
            t = max(self._now, 0.0)
        self.transmit(t, transmissions, positions)
        return self.due(t)

    # ---- inspection ---------------------------------------------------------------------------
    def static_loss_probability(self, distance_m: float, payload_bytes: int) -> float:
        """Loss probability [-] of a packet of ``payload_bytes`` [B] at ``distance_m`` [m] ≤ d_c from
        the distance law and the SNR (not the Gilbert-Elliott state, which has memory)."""
        keep = 1.0 - self.link.distance_loss(distance_m, self.range_m)
        snr = self.link.snr
        if snr is not None:
            level = snr_db(
                distance_m,
                source_level_db=snr.source_level_db,
                f_khz=snr.frequency_khz,
                bandwidth_hz=snr.bandwidth_hz,
                spreading_factor=snr.spreading_factor,
                shipping=snr.shipping,
                wind_m_s=snr.wind_m_s,
            )
            bits = self.link.packet_bits(payload_bytes)
            keep *= 1.0 - per_from_snr(level, bits, snr.bandwidth_hz, self.link.bit_rate_bps)
        return 1.0 - keep

    def link_summary(self) -> dict[str, dict[str, float | int]]:
        """Counters of every directed link, by "sender->receiver", in sorted order; on a link with
        a bit rate also ``bits_per_s`` (the sender's bits on the air over the channel's time so
        far, or until its last transmission ends if that is later: what its queue still held
        [bit/s]) against ``capacity_bps`` (the link's bit rate [bit/s])."""
        summary = {key: self.counters[key].as_dict() for key in sorted(self.counters)}
        if self.link.bit_rate_bps is not None and self._now > 0.0:
            for key, row in summary.items():
                sender = key.partition("->")[0]
                row["bits_per_s"] = row["bits_on_air"] / max(self._now, self._busy_until.get(sender, 0.0))
                row["capacity_bps"] = self.link.bit_rate_bps
        return summary

    def totals(self) -> LinkCounters:
        """The counters of all links added up (``delay_max_s``: the largest)."""
        total = LinkCounters()
        for c in self.counters.values():
            total.sent += c.sent
            total.delivered += c.delivered
            total.dropped_range += c.dropped_range
            total.dropped_loss += c.dropped_loss
            total.dropped_queue += c.dropped_queue
            total.dropped_outage += c.dropped_outage
            total.dropped_collision += c.dropped_collision
            total.dropped_half_duplex += c.dropped_half_duplex
            total.frames_sent += c.frames_sent
            total.frames_delivered += c.frames_delivered
            total.bits_on_air += c.bits_on_air
            total.delay_sum_s += c.delay_sum_s
            total.distance_sum_m += c.distance_sum_m
            total.bytes_delivered += c.bytes_delivered
            total.delay_max_s = max(total.delay_max_s, c.delay_max_s)
        return total

    @property
    def in_flight(self) -> int:
        """Deliveries scheduled and not yet returned by ``due``."""
        return sum(len(heap) for heap in self._scheduled.values())

    # ---- internals ----------------------------------------------------------------------------
    def _loss_probability(
        self, link_key: str, distance_m: float, payload_bytes: int, u_state: float
    ) -> float:
        """Loss probability [-] of one packet on ``link_key``, after stepping the link's
        Gilbert-Elliott chain (if enabled) with the uniform ``u_state``: a good link turns bad if
        u < p_good_to_bad, a bad one good if u < p_bad_to_good."""
        loss = self.static_loss_probability(distance_m, payload_bytes)
        ge = self.link.gilbert_elliott
        if ge is None:
            return loss
        bad = self._bad_state.get(link_key, False)
        bad = (u_state >= ge.p_bad_to_good) if bad else (u_state < ge.p_good_to_bad)
        self._bad_state[link_key] = bad
        return 1.0 - (1.0 - loss) * (1.0 - (ge.loss_in_bad if bad else ge.loss_in_good))

    def _start_sending(self, sender: str, start: float, end: float) -> None:
        """Shared medium: ``sender`` is on the air over [start, end] [s]; whatever it is receiving
        meanwhile is lost to it (half duplex)."""
        self._sending.setdefault(sender, []).append((start, end))
        for other_start, other_end, reception in self._on_air.get(sender, []):
            if reception is not None and _overlap(start, end, other_start, other_end):
                self._deafened.add(reception)

    def _receive_on_air(
        self, receiver: str, start: float, end: float, reception: int, scheduled: bool
    ) -> None:
        """Shared medium: a reception at ``receiver`` over [start, end] [s]: it collides with every
        other reception overlapping it there, and is lost if the receiver is sending meanwhile.
        ``scheduled``: it will be delivered unless the medium loses it (only such are marked)."""
        on_air = self._on_air.setdefault(receiver, [])
        own = reception if scheduled else None
        for other_start, other_end, other in on_air:
            if _overlap(start, end, other_start, other_end):
                self._collided.update(r for r in (own, other) if r is not None)
        if own is not None:
            for send_start, send_end in self._sending.get(receiver, []):
                if _overlap(start, end, send_start, send_end):
                    self._deafened.add(own)
        on_air.append((start, end, own))

    def _forget_past(self) -> None:
        """Intervals that ended before now can overlap nothing offered from now on."""
        now = self._now
        for vid, intervals in self._on_air.items():
            self._on_air[vid] = [i for i in intervals if i[1] > now - TIME_TOLERANCE_S]
        for vid, spans in self._sending.items():
            self._sending[vid] = [s for s in spans if s[1] > now - TIME_TOLERANCE_S]

    def _advance(self, t: float) -> None:
        if not np.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        if t < self._now - TIME_TOLERANCE_S:
            raise ValueError(
                f"the channel's clock cannot go back: asked for t = {t} s after t = {self._now} s"
            )
        self._now = max(self._now, t)
        if self.link.shared_medium:
            self._forget_past()

    def _enqueue(self, sender: str, t: float, n_bytes: int) -> tuple[float, float, bool]:
        """Place one transmission of ``n_bytes`` [B] in the sender's queue: its start on the air [s],
        its air time [s], and whether the queue accepted it."""
        waiting = self._waiting.setdefault(sender, deque())
        while waiting and waiting[0] <= t + TIME_TOLERANCE_S:
            waiting.popleft()
        start = max(t, self._busy_until.get(sender, t))
        if self.schedule is not None:
            start = self.schedule.next_start(sender, start)
        air = self.link.air_time_s(n_bytes)
        if start > t + TIME_TOLERANCE_S:
            limit = self.link.tx_queue_limit
            if limit is not None and len(waiting) >= limit:
                return start, air, False
            waiting.append(start)
        self._busy_until[sender] = start + air
        return start, air, True


def IdealChannel(range_m: float, seed: int = 0) -> AcousticChannel:  # noqa: N802 (the old class's name)
    """The paper's proximity graph (eq. 3): an ``AcousticChannel`` with the ideal preset."""
    return AcousticChannel(LinkSettings(preset="ideal"), range_m, seed)


def _overlap(a_start: float, a_end: float, b_start: float, b_end: float) -> bool:
    """Whether two closed intervals [s] share more than ``TIME_TOLERANCE_S``."""
    return a_start < b_end - TIME_TOLERANCE_S and b_start < a_end - TIME_TOLERANCE_S


def _as_payloads(value: Payloads) -> list[bytes]:
    if isinstance(value, bytes | bytearray | memoryview):
        return [bytes(value)]
    if isinstance(value, str) or not all(isinstance(p, bytes | bytearray | memoryview) for p in value):
        raise TypeError("a transmission is bytes or a sequence of bytes")
    return [bytes(p) for p in value]
