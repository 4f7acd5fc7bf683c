"""What every swarm process has in common: its Zenoh session, its inbox, its liveliness token.

A ``Node`` opens one session (``swarm.runtime.bus``), turns every subscription into decoded, validated
messages taken from one thread-safe inbox (an invalid message is dropped and counted, never raised),
declares the process's liveliness token, and closes everything on the way out, including on
SIGTERM. Zenoh callbacks only enqueue the payload: they never block, never call Zenoh and never
decode. The decoding is done by the thread that takes the message (``next_message``): a callback
runs in Zenoh's receiving thread holding the GIL, and on a busy machine every microsecond it
holds it is one the process's main thread (the solver, the channel) waits for.
"""

from __future__ import annotations

import dataclasses
import queue
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import FrameType, TracebackType

import zenoh

from swarm import wire
from swarm.runtime.bus import BusConfig, open_session
from swarm.wire.keys import Keys
from swarm.wire.parts import split_delivery, split_stats

DELIVERY = zenoh.CongestionControl.BLOCK
"""How every message is put: never dropped. Zenoh's default, DROP, drops a message that finds a
transmit queue full for 1 ms, and since Zenoh 1.1 at once where a queue is congested
(eclipse-zenoh/zenoh#1627): on two busy cores a vehicle or the recorder is often slow to read,
and a lockstep run would then wait for a delivery that never comes, or a recording miss a
message. BLOCK waits for room instead and, only after the transport's ``wait_before_close``,
closes the connection (zenoh#2587), which the peers see as a lost process."""


def in_receiving_thread(callback: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback:
    """``callback`` as a subscription handler run in Zenoh's own receiving thread
    (``indirect=False``), not in a Python thread of its own that every sample has to wake. The
    callback must only take the sample and return: it holds up that thread meanwhile."""
    return zenoh.handlers.Callback(callback, indirect=False)


class Stopped(Exception):
    """The process was asked to stop (SIGTERM/SIGINT) or a wait ran out."""


@dataclass(frozen=True)
class LivelinessChange:
    """A liveliness token appeared (``alive``) or disappeared: its process started or is gone
    (stopped, killed, or cut off from the network)."""

    key: str
    alive: bool


class Node:
    def __init__(self, role: str, process_id: str, keys: Keys, bus: BusConfig) -> None:
        self.role = role
        self.process_id = process_id
        self.keys = keys
        self.inbox: queue.SimpleQueue[tuple[str, bytes | LivelinessChange]] = queue.SimpleQueue()
        """What the subscriptions received, undecoded (``next_message`` decodes it)."""
        self.dropped: Counter[str] = Counter()
        """Invalid messages dropped, by reason."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.session: zenoh.Session = open_session(bus)
        self._subscribers: list[zenoh.Subscriber] = []
        self._token: zenoh.LivelinessToken | None = None
        self._starting_token: zenoh.LivelinessToken | None = None

    # ---- lifecycle -----------------------------------------------------------------------------
    def __enter__(self) -> Node:
        if threading.current_thread() is threading.main_thread():  # tests run nodes in threads
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._on_signal)
        return self

    def request_stop(self) -> None:
        self._stop.set()

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._stop.set()

    def close(self) -> None:
        for token in (self._token, self._starting_token):
            if token is not None:
                token.undeclare()
        self._token = self._starting_token = None
        for sub in self._subscribers:
            sub.undeclare()
        self._subscribers.clear()
        self.session.close()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def announce_starting(self) -> None:
        """Declare this process started but not ready (``keys.starting``): it is preparing, which
        can take minutes (a first run compiles its solvers). ``announce`` withdraws it."""
        self._starting_token = self.session.liveliness().declare_token(
            self.keys.starting(self.role, self.process_id)
        )

    def announce(self) -> None:
        """Declare this process alive; call after every subscription is in place."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.role, self.process_id))
        if self._starting_token is not None:
            self._starting_token.undeclare()
            self._starting_token = None

    # ---- messages ------------------------------------------------------------------------------
    def subscribe(self, key_expr: str) -> None:
        inbox = self.inbox

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

        self._subscribers.append(self.session.declare_subscriber(key_expr, in_receiving_thread(on_sample)))

    def watch_liveliness(self, key_expr: str) -> None:
        """Liveliness tokens under ``key_expr`` appearing or disappearing arrive in the inbox as
        ``LivelinessChange`` (the ones already up first)."""

        def on_change(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            self.inbox.put((key, LivelinessChange(key, sample.kind == zenoh.SampleKind.PUT)))

        self._subscribers.append(
            self.session.liveliness().declare_subscriber(key_expr, on_change, history=True)
        )

    def put(self, key: str, message: wire.RuntimeMessage) -> None:
        """Send ``message`` on ``key``; a delivery or counters too large for one message go in
        parts (``swarm.wire.parts``), since a receiver refuses a larger one unread (in lockstep a
        vehicle would then wait for that step's delivery to the end)."""
        if isinstance(message, wire.Stats):
            try:
                parts: list[wire.RuntimeMessage] = list(split_stats(message))
            except wire.WireError as exc:  # counters that cannot be sent: say so in their place
                self.count_dropped("counters too large to send")
                unsent = {"unsent": str(exc)[:100], "dropped": dict(self.dropped)}
                parts = [dataclasses.replace(message, stats=unsent)]
            for part in parts:
                self.session.put(key, wire.encode(part), congestion_control=DELIVERY)
            return
        payload = wire.encode(message)
        if len(payload) <= wire.MAX_MESSAGE_BYTES or not isinstance(message, wire.Delivery):
            self.session.put(key, payload, congestion_control=DELIVERY)
            return
        try:
            deliveries, too_large = split_delivery(message)
        except wire.WireError:  # more parts than a receiver takes: the step delivers nothing
            self.count_dropped("delivery in too many parts")
            deliveries, too_large = [dataclasses.replace(message, items=())], []
        for _ in too_large:
            self.count_dropped("payload too large for a delivery")
        for part in deliveries:
            self.session.put(key, wire.encode(part), congestion_control=DELIVERY)

    def next_message(self, timeout_s: float) -> tuple[str, wire.RuntimeMessage | LivelinessChange] | None:
        """The next valid message, or None after ``timeout_s``; raises Stopped when asked to stop.
        An invalid one is dropped and counted (by the reason's first words) on the way."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._stop.is_set():
                raise Stopped(f"{self.role} {self.process_id}: stop requested")
            remaining = deadline - time.monotonic()
            try:
                if remaining <= 0:
                    key, item = self.inbox.get_nowait()
                else:
                    key, item = self.inbox.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                if remaining <= 0:
                    return None
                continue
            if isinstance(item, LivelinessChange):
                return key, item
            try:
                return key, wire.decode(item)
            except wire.WireError as exc:
                self.count_dropped(str(exc).split(":")[0])

    def count_dropped(self, reason: str) -> None:
        with self._lock:
            self.dropped[reason] += 1

    def tokens(self, key_expr: str) -> set[str]:
        """The keys of the liveliness tokens under ``key_expr`` that exist now."""
        return {str(reply.ok.key_expr) for reply in self.session.liveliness().get(key_expr) if reply.ok}

    def wait_for_tokens(
        self,
        expected: set[str],
        timeout_s: float,
        on_wait: Callable[[set[str]], None] | None = None,
        preparing: Mapping[str, str] | None = None,
        prepare_timeout_s: float = 0.0,
    ) -> None:
        """Block until a liveliness token exists for every key in ``expected``, for at most
        ``timeout_s``. ``preparing`` maps an expected key to the token its process holds while
        it prepares (``announce_starting``): while that one stands, the process is waited for up
        to ``prepare_timeout_s`` in all; once it has stood and is gone with no ready token in
        its place, the process exited while preparing, and the wait ends at once."""
        preparing = preparing or {}
        started = time.monotonic()
        seen_preparing: set[str] = set()
        while True:
            # The starting tokens before the ready ones: a process declares its ready token
            # before it withdraws its starting token, so one of the two is always seen.
            standing = self.tokens(self.keys.starting()) if preparing else set()
            missing = expected - self.tokens(self.keys.alive())
            if not missing:
                return
            if on_wait is not None:
                on_wait(missing)
            if self._stop.is_set():
                raise Stopped("stop requested while waiting for processes")
            still = {key for key in missing if preparing.get(key) in standing}
            exited = (missing - still) & seen_preparing
            if exited:
                raise Stopped(f"processes exited while preparing: {sorted(exited)}")
            seen_preparing |= still
            elapsed = time.monotonic() - started
            if (elapsed > timeout_s and missing - still) or elapsed > max(timeout_s, prepare_timeout_s):
                raise Stopped(f"processes never came up: {sorted(missing)}")
            time.sleep(0.05)
