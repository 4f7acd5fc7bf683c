"""Watching a run live: the Foxglove SDK's WebSocket server, and ``swarm serve`` of a recording.

One server per run, in the recorder process (``swarm run --live``, ``swarm record --live``): it is
a second sink of the ``foxglove.Context`` the recording is logged on
(``swarm.results.recording``), so it serves the very channels of run.mcap (``/scene``, ``/tf``,
the ``/plot`` channel and the raw per-key channels such as ``telemetry/auv1``), each message
as it is recorded: a message is built and encoded once, for both sinks. The server sends a client
only the channels it has subscribed to (nothing is queued for a channel no client watches), from
its own threads, and a slow client loses its oldest messages (the SDK's per-client backlog)
rather than slowing the recorder.

``swarm serve RUN_DIR`` makes the same channels from a finished run.mcap (its schemas and
encodings as recorded, so recordings made before the SDK, with JSON scenes, are served too) and
plays the messages at their recorded pace, or ``speed`` times faster, keeping their log times.

Clients speak the Foxglove WebSocket protocol, which this SDK's server accepts under the
subprotocol name ``foxglove.sdk.v1`` (not the older ``foxglove.websocket.v1``): the Foxglove app,
or ``websockets`` in the tests.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
SERVER_NAME = "dnmpc-swarm"
SUBPROTOCOL = "foxglove.sdk.v1"


class LivePortBusy(RuntimeError):
    """The live server's address is taken (or cannot be bound); the message names the port."""


@dataclass(frozen=True)
class LiveSettings:
    """Where the live server listens, and how long the run may wait for a client to subscribe
    before it starts (0: it does not wait)."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    wait_client_s: float = 0.0

    def flags(self) -> list[str]:
        """The same settings as ``swarm record`` flags (for the recorder ``swarm run`` starts)."""
        return [
            "--live",
            "--live-host",
            self.host,
            "--live-port",
            str(self.port),
            "--live-wait-client",
            f"{self.wait_client_s:g}",
        ]


def _busy(host: str, port: int, why: str) -> LivePortBusy:
    return LivePortBusy(
        f"--live-port {port}: cannot listen on {host}:{port} ({why}); "
        "choose another port with --live-port, or stop what is using it"
    )


def check_port_free(host: str, port: int) -> None:
    """Raise ``LivePortBusy`` when ``host:port`` cannot be bound now: ``swarm run`` checks before
    it starts any process, so that a busy port is an error at once, not a failed recorder."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a server binds
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise _busy(host, port, exc.strerror or str(exc)) from None


class _Subscriptions(ServerListener):
    """The server's listener (the SDK's protocol class, for its no-op callbacks): notes
    subscriptions, so that a run (or a playback) can wait for its first client."""

    def __init__(self) -> None:
        self.first = threading.Event()
        self.topics: set[str] = set()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.topics.add(channel.topic)
        self.first.set()


@dataclass
class LiveServer:
    """A started server and its listener."""

    server: WebSocketServer
    subscriptions: _Subscriptions

    @property
    def port(self) -> int:
        return self.server.port

    def wait_for_client(self, timeout_s: float) -> bool:
        """Until a client has subscribed to a channel (True), or ``timeout_s`` has passed."""
        return (
            self.subscriptions.first.wait(timeout_s) if timeout_s > 0 else self.subscriptions.first.is_set()
        )

    def stop(self) -> None:
        self.server.stop()


def start_live_server(
    context: foxglove.Context, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT
) -> LiveServer:
    """The WebSocket server on ``context`` at ``host:port`` (0: a free port, see ``.port``)."""
    subscriptions = _Subscriptions()
    try:
        server = foxglove.start_server(
            name=SERVER_NAME, host=host, port=port, context=context, server_listener=subscriptions
        )
    except RuntimeError as exc:
        raise _busy(host, port, str(exc)) from None
    return LiveServer(server, subscriptions)


# ---- swarm simulate --live ---------------------------------------------------------------------


class LiveSimulation:
    """``swarm simulate --live``: the drawn channels (``swarm.results.recording.FoxgloveChannels``)
    and the raw ``telemetry/<id>`` channels (msgpack, as a run's) on a live server, fed by the
    single-process driver's ``on_step``; there is no recording. A context manager: the server
    stops at its end."""

    def __init__(self, mission: Any, settings: LiveSettings) -> None:
        from swarm.results.recording import FoxgloveChannels
        from swarm.results.scene import RAW_ENCODING, SceneBuilder

        self.context = foxglove.Context()
        self.channels = FoxgloveChannels(self.context, SceneBuilder(mission))
        self.telemetry = {
            agent_id: self.context._create_channel(
                f"telemetry/{agent_id}", message_encoding=RAW_ENCODING, schema=None
            )
            for agent_id in mission.chain_order()
        }
        self.server = start_live_server(self.context, settings.host, settings.port)
        self.port = self.server.port
        self.wait_client_s = settings.wait_client_s

    def __enter__(self) -> LiveSimulation:
        self.server.wait_for_client(self.wait_client_s)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.stop()

    def step(self, k: int, t: float, rows: dict[str, dict]) -> None:
        from swarm import wire

        now = time.time_ns()
        for agent_id, row in rows.items():
            self.telemetry[agent_id].log(wire.encode(wire.Telemetry(agent_id, k, t, row)), now)
        self.channels.step(k, t, rows, {}, now)


# ---- swarm serve -------------------------------------------------------------------------------


@dataclass
class Playback:
    """What ``serve_recording`` played."""

    messages: int
    channels: int
    duration_s: float
    """Wall time from the first message to the last."""


def _channels_of(path: Path) -> tuple[dict[int, Any], dict[int, Any]]:
    """Schemas and channels of a recording, by id (read through once, so that every channel is
    advertised before the first message is played)."""
    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
        except Exception:  # noqa: BLE001 - a truncated file: what came before the damage
            pass
    return schemas, channels


def serve_recording(
    path: Path,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    speed: float = 1.0,
    wait_client_s: float = 60.0,
    hold_s: float = 1.0,
    on_ready: Callable[[int], None] | None = None,
    stopping: Callable[[], bool] = lambda: False,
) -> Playback:
    """Play ``path`` (a run.mcap) to a WebSocket server at ``host:port``: the recorded channels,
    each message at its recorded log time divided by ``speed``. Playback starts once a client
    has subscribed (and the subscriptions it sends with it have arrived), or after
    ``wait_client_s``; the server stays up ``hold_s`` after the last message. ``on_ready(port)``
    is called once the server listens."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    if speed <= 0:
        raise ValueError(f"--speed {speed:g}: must be > 0")
    path = Path(path)
    schemas, records = _channels_of(path)
    if not records:
        raise ValueError(f"{path}: no channels to serve")
    context = foxglove.Context()
    channels: dict[int, Any] = {}
    for channel_id, record in records.items():
        schema = schemas.get(record.schema_id)
        sdk_schema = (
            foxglove.Schema(name=schema.name, encoding=schema.encoding, data=bytes(schema.data))
            if schema is not None
            else None
        )
        channels[channel_id] = context._create_channel(
            record.topic,
            message_encoding=record.message_encoding,
            schema=sdk_schema,
            metadata=dict(record.metadata),
        )
    live = start_live_server(context, host, port)  # every channel advertised as a client connects
    try:
        if on_ready is not None:
            on_ready(live.port)
        if live.wait_for_client(wait_client_s):
            time.sleep(0.2)  # a client subscribes to its topics in a burst: let the rest arrive
        played = 0
        first_log: int | None = None
        started = time.monotonic()
        with open(path, "rb") as stream:
            try:
                for record in StreamReader(stream).records:
                    if stopping():
                        break
                    if not isinstance(record, Message) or record.channel_id not in channels:
                        continue
                    if first_log is None:
                        first_log, started = record.log_time, time.monotonic()
                    due = started + (record.log_time - first_log) / 1e9 / speed
                    wait = due - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    channels[record.channel_id].log(bytes(record.data), record.log_time)
                    played += 1
            except Exception:  # noqa: BLE001 - a truncated file is played up to its damage
                pass
        duration = time.monotonic() - started
        deadline = time.monotonic() + hold_s
        while time.monotonic() < deadline and not stopping():
            time.sleep(0.05)
        return Playback(played, len(channels), duration)
    finally:
        live.stop()
