"""A Foxglove WebSocket client, written from the protocol with ``websockets``: what the Foxglove
app does when it opens a live connection, reduced to what the tests look at.

It reads the server's ``serverInfo`` and every ``advertise``, subscribes to the topics it is
asked for as soon as they are advertised, and keeps each message it receives (binary opcode 1:
subscription id, log time, payload) until the server closes the connection or ``enough`` says
it has what it needs."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"
"""What the SDK's server (0.30) accepts: it refuses the older name ``foxglove.websocket.v1`` (HTTP
400, "Missing expected sec-websocket-protocol header"); the messages are the same."""
MESSAGE_DATA = 0x01


def free_port() -> int:
    """A loopback port free now (the server binds it a moment later)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class Watched:
    server_info: dict[str, Any] | None = None
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Advertised channels by id (the advertisement as sent: topic, encoding, schemaName, schema, ...)."""
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    """(log time [ns], payload) of each received message, by topic, in arrival order."""
    subscribed: set[str] = field(default_factory=set)

    def by_topic(self, topic: str) -> dict[str, Any]:
        (channel,) = [c for c in self.channels.values() if c["topic"] == topic]
        return channel

    def schema_data(self, topic: str) -> bytes:
        """The channel's schema as bytes (a protobuf schema is sent base64-encoded)."""
        channel = self.by_topic(topic)
        if channel.get("schemaEncoding") == "protobuf":
            return base64.b64decode(channel["schema"])
        return channel["schema"].encode()


async def _watch(
    url: str,
    topics: Iterable[str] | None,
    enough: Callable[[Watched], bool],
    connect_s: float,
    total_s: float,
) -> Watched:
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    wanted = set(topics) if topics is not None else None
    watched = Watched()
    deadline = time.monotonic() + connect_s
    while True:
        try:
            socket_ = await connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    assert socket_.subprotocol == SUBPROTOCOL
    subscriptions: dict[int, str] = {}
    end = time.monotonic() + total_s
    async with socket_:
        while not enough(watched):
            try:
                frame = await asyncio.wait_for(socket_.recv(), timeout=max(0.1, end - time.monotonic()))
            except (ConnectionClosed, asyncio.TimeoutError):
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "serverInfo":
                    watched.server_info = op
                elif op["op"] == "advertise":
                    new = []
                    for channel in op["channels"]:
                        watched.channels[channel["id"]] = channel
                        topic = channel["topic"]
                        if (wanted is None or topic in wanted) and topic not in watched.subscribed:
                            sub_id = len(subscriptions) + 1
                            subscriptions[sub_id] = channel["topic"]
                            watched.subscribed.add(channel["topic"])
                            new.append({"id": sub_id, "channelId": channel["id"]})
                    if new:
                        await socket_.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame and frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = subscriptions[sub_id]
                watched.messages.setdefault(topic, []).append((log_time, bytes(frame[13:])))
    return watched


def watch(
    url: str,
    topics: Iterable[str] | None,
    enough: Callable[[Watched], bool] = lambda w: False,
    connect_s: float = 60.0,
    total_s: float = 300.0,
) -> Watched:
    """Connect to ``url`` (retrying for ``connect_s`` while nothing listens), subscribe to
    ``topics`` (None: every channel) and collect until the server closes, ``enough(watched)``
    holds or ``total_s`` has passed."""
    return asyncio.run(_watch(url, topics, enough, connect_s, total_s))
