"""The base computer (``swarm coordinator``): the mission clock, and AUV1's commands.

It pushes the reference trajectory and the time-scheduled formation vectors (Table 1) to the
chain head only; the other AUVs learn their formation vectors through the chain. It owns the
clock: in lockstep, tick k+1 goes out when every agent reported step k done; in real time, ticks
go out on the wall clock, every control period, whoever is late.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Collection

from link_emulator.process import EMULATOR_ID
from swarm import wire
from swarm.bus import BusConfig
from swarm.keys import Keys
from swarm.mission import Mission
from swarm.node import Node, Stopped

COORDINATOR_ID = "coordinator"
STARTUP_TIMEOUT_S = 120.0
STEP_TIMEOUT_S = 300.0


def run_coordinator(
    mission: Mission,
    keys: Keys,
    bus: BusConfig,
    realtime: bool = False,
    on_step: Callable[[int], None] | None = None,
    wait_for: Collection[str] = (),
) -> int:
    """``wait_for``: further liveliness keys to wait for before the clock starts (the recorder's)."""
    from swarm.simulate import command_for

    agents = mission.chain_order()
    dt = mission.timing.control_dt_s
    with Node("coordinator", COORDINATOR_ID, keys, bus) as node:
        node.subscribe(keys.done())
        node.announce()
        try:
            expected = {keys.alive("agent", a) for a in agents} | {keys.alive("emulator", EMULATOR_ID)}
            expected |= set(wait_for)
            node.wait_for_tokens(expected, STARTUP_TIMEOUT_S)
            node.put(keys.command(mission.head), command_for(mission, 0, 0.0))
            done: dict[int, set[str]] = {}
            started = time.monotonic()
            for k in range(mission.n_steps):
                node.put(keys.tick, wire.Tick(COORDINATOR_ID, k, k * dt, commands=1))
                if realtime:
                    wake = started + (k + 1) * dt
                    while time.monotonic() < wake:
                        node.next_message(max(0.0, wake - time.monotonic()))
                    continue
                while len(done.get(k, ())) < len(agents):
                    got = node.next_message(STEP_TIMEOUT_S)
                    if got is None:
                        raise Stopped(
                            f"coordinator: step {k} not done by {sorted(set(agents) - done.get(k, set()))}"
                        )
                    _, message = got
                    if isinstance(message, wire.Done) and message.sender in agents:
                        done.setdefault(message.step, set()).add(message.sender)
                done.pop(k, None)
                if on_step is not None:
                    on_step(k)
        except Stopped as reason:
            print(f"coordinator: stopping: {reason}", file=sys.stderr)
        node.put(keys.tick, wire.Tick(COORDINATOR_ID, mission.n_steps, mission.n_steps * dt, stop=True))
        node.put(
            keys.stats("coordinator", COORDINATOR_ID),
            wire.Stats(COORDINATOR_ID, 0, 0.0, {"steps": mission.n_steps}),
        )
        time.sleep(0.2)
    return 0
