"""A Zenoh router of a test's own on loopback (``swarm.runtime.bus``: multicast scouting off)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from swarm.runtime.bus import free_loopback_port, open_session, router_config


@contextmanager
def open_loopback_router() -> Iterator[str]:
    """A router on a free port of 127.0.0.1, open for the ``with`` block: yields its endpoint
    (``tcp/127.0.0.1:PORT``) and closes it after."""
    port = free_loopback_port()
    router = open_session(router_config(port))
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        router.close()
