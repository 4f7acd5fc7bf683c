"""The start-up wait (``Node.wait_for_tokens``) over a real loopback Zenoh router: a process that
has started and is still preparing (its starting token, ``Node.announce_starting``) is waited
for beyond the start-up limit, one that never started is not, and one that exits while
preparing ends the wait at once."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from swarm.runtime.bus import client_config
from swarm.runtime.node import Node, Stopped
from swarm.wire.keys import Keys

STARTUP_S = 0.6
"""The start-up limit the tests give: short, so that a wait beyond it shows."""


def _waiter(endpoint: str, keys: Keys) -> Node:
    return Node("coordinator", "coordinator", keys, client_config(endpoint))


@contextmanager
def _preparing_agent(endpoint: str, keys: Keys) -> Iterator[Node]:
    """auv1's node, holding its starting token, closed after the block."""
    with Node("agent", "auv1", keys, client_config(endpoint)) as agent:
        agent.announce_starting()
        yield agent


def _later(delay_s: float, action: object) -> threading.Timer:
    timer = threading.Timer(delay_s, action)  # type: ignore[arg-type]
    timer.start()
    return timer


def test_a_preparing_process_is_waited_for_beyond_the_startup_limit(loopback_router: str) -> None:
    keys = Keys("startup-ready")
    ready, starting = keys.alive("agent", "auv1"), keys.starting("agent", "auv1")
    with _waiter(loopback_router, keys) as waiter, _preparing_agent(loopback_router, keys) as agent:
        # Ready three start-up limits later, as a vehicle compiling its solver would be.
        timer = _later(3 * STARTUP_S, agent.announce)
        began = time.monotonic()
        waiter.wait_for_tokens({ready}, STARTUP_S, preparing={ready: starting}, prepare_timeout_s=30.0)
        waited = time.monotonic() - began
        timer.join()
        assert waited >= 3 * STARTUP_S
        # Ready withdraws the starting token: only the ready one stands.
        deadline = time.monotonic() + 5.0
        while waiter.tokens(keys.starting()) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert waiter.tokens(keys.starting()) == set()
        assert ready in waiter.tokens(keys.alive())


def test_a_process_that_never_starts_ends_the_wait_at_the_startup_limit(loopback_router: str) -> None:
    keys = Keys("startup-absent")
    ready, starting = keys.alive("agent", "auv1"), keys.starting("agent", "auv1")
    with _waiter(loopback_router, keys) as waiter:
        began = time.monotonic()
        with pytest.raises(Stopped, match="never came up"):
            waiter.wait_for_tokens({ready}, STARTUP_S, preparing={ready: starting}, prepare_timeout_s=30.0)
        assert STARTUP_S <= time.monotonic() - began < 10 * STARTUP_S


def test_a_process_that_exits_while_preparing_ends_the_wait_at_once(loopback_router: str) -> None:
    keys = Keys("startup-exits")
    ready, starting = keys.alive("agent", "auv1"), keys.starting("agent", "auv1")
    with _waiter(loopback_router, keys) as waiter:
        agent = Node("agent", "auv1", keys, client_config(loopback_router))
        agent.announce_starting()
        timer = _later(2 * STARTUP_S, agent.close)  # its solver failed to compile, say
        began = time.monotonic()
        with pytest.raises(Stopped, match="exited while preparing"):
            waiter.wait_for_tokens({ready}, STARTUP_S, preparing={ready: starting}, prepare_timeout_s=30.0)
        timer.join()
        # Well before the preparation limit (30 s): at its exit, not at a limit.
        assert 2 * STARTUP_S <= time.monotonic() - began < 10.0


def test_preparation_has_a_limit_too(loopback_router: str) -> None:
    keys = Keys("startup-hangs")
    ready, starting = keys.alive("agent", "auv1"), keys.starting("agent", "auv1")
    with _waiter(loopback_router, keys) as waiter, _preparing_agent(loopback_router, keys):
        began = time.monotonic()
        with pytest.raises(Stopped, match="never came up"):
            waiter.wait_for_tokens(
                {ready}, STARTUP_S, preparing={ready: starting}, prepare_timeout_s=3 * STARTUP_S
            )
        assert 3 * STARTUP_S <= time.monotonic() - began < 10 * STARTUP_S


def test_the_emulator_waits_for_the_clock_without_a_step_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    """Before the first tick the vehicles may still be compiling: the emulator outwaits its step
    limit then, and ends at the coordinator's stop tick. Once the clock runs, a step that never
    completes ends it at that limit."""
    import link_emulator.process as emulator_process
    from link_emulator.process import run_link_emulator
    from swarm import wire
    from tests.support.bus import open_loopback_router
    from tests.support.missions import chain_mission

    monkeypatch.setattr(emulator_process, "STEP_TIMEOUT_S", STARTUP_S)
    mission = chain_mission([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    for clock_runs in (False, True):
        keys = Keys(f"startup-emulator-{int(clock_runs)}")
        with open_loopback_router() as endpoint, _waiter(endpoint, keys) as coordinator:
            thread = threading.Thread(target=run_link_emulator, args=(mission, keys, client_config(endpoint)))
            thread.start()
            coordinator.wait_for_tokens({keys.alive("emulator", "emulator")}, 10.0)
            if clock_runs:
                coordinator.put(keys.tick, wire.Tick("coordinator", 0, 0.0))  # step 0 never done
            thread.join(timeout=4 * STARTUP_S)
            assert thread.is_alive() != clock_runs  # stopped at its step limit only once ticked
            coordinator.put(keys.tick, wire.Tick("coordinator", 0, 0.0, stop=True))
            thread.join(timeout=10.0)
            assert not thread.is_alive()
