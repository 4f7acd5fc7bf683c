"""Zenoh session configuration and the helpers every process uses to open and close one.

By default a session listens and connects only on 127.0.0.1 and has multicast scouting (and
gossip) off: nothing is sent to any other address unless the user configures endpoints.
Sessions are always closed explicitly (an unclosed session with subscribers can hang the
interpreter at exit), and processes are started fresh, never forked with a session open.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

LOOPBACK = "127.0.0.1"


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((LOOPBACK, 0))
        return int(sock.getsockname()[1])


@dataclass(frozen=True)
class BusConfig:
    """How one process joins the run's Zenoh network."""

    mode: str = "client"
    """``client`` (connects to a router), ``peer`` or ``router``."""
    connect: Sequence[str] = ()
    """Endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``."""
    listen: Sequence[str] = ()
    """Endpoints to listen on; empty for a client."""
    extra: dict[str, object] = field(default_factory=dict)
    """Further Zenoh config entries (JSON5 path → value), e.g. authentication."""

    def zenoh_config(self) -> zenoh.Config:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"bus mode {self.mode!r}: expected one of client, peer, router")
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/gossip/enabled", "false")
        config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.mode != "client":
            config.insert_json5("scouting/delay", "0")
        for path, value in self.extra.items():
            config.insert_json5(path, json.dumps(value))
        return config


def router_config(port: int, host: str = LOOPBACK) -> BusConfig:
    return BusConfig(mode="router", listen=[f"tcp/{host}:{port}"])


def client_config(endpoint: str) -> BusConfig:
    return BusConfig(mode="client", connect=[endpoint])


_LOG_LEVEL = "error"
"""Zenoh's own log (to standard output, which a run's processes write into their log file;
``swarm bench --json`` moves it to standard error), unless ``RUST_LOG`` says otherwise: at this
level it names what the runtime cannot see for itself, e.g. a transport it closed ("Unable to
push non droppable network message ... Closing transport!")."""
_log_started = False


def open_session(config: BusConfig) -> zenoh.Session:
    global _log_started
    if not _log_started:  # once a process: the logger cannot be installed twice
        zenoh.init_log_from_env_or(_LOG_LEVEL)
        _log_started = True
    return zenoh.open(config.zenoh_config())
