"""The base computer (``swarm coordinator``): the mission clock, and AUV1's commands.

It pushes the reference trajectory and the time-scheduled formation vectors (Table 1) to the
chain head only; the other AUVs learn their formation vectors through the chain. It owns the
clock: in lockstep, tick k+1 goes out when every live agent has reported step k −
``LOCKSTEP_LEAD`` done (the vehicles may be that many steps apart); in real time, ticks go out on
the wall clock, every control period, whoever is late.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Collection

from swarm import wire
from swarm.mission import Mission
from swarm.runtime.bus import BusConfig
from swarm.runtime.node import LivelinessChange, Node, Stopped
from swarm.sim.commander import Commander
from swarm.wire.keys import COORDINATOR_ID, EMULATOR_ID, Keys

STARTUP_TIMEOUT_S = 120.0
"""How long the coordinator waits for the processes to start (their sessions open)."""
PREPARE_TIMEOUT_S = 1800.0
"""How long it waits in all for an agent that has started and is preparing: a first run on a
slow host compiles its solvers for minutes (``swarm compile`` does it ahead)."""
STEP_TIMEOUT_S = 300.0
LOCKSTEP_LEAD = 1
"""Lockstep: tick k+1 goes out once every live agent has done step k − LOCKSTEP_LEAD (0: step k).
With 1, a vehicle that has finished step k may start step k+1 while another still computes step
k: on a link with delays, what its step k+1 needs is all in by then (its own plant state, the
deliveries that the emulator sends a step ahead, the command sent with the tick), so the results
are those of a run with 0, and the cores are not left idle while the slowest vehicle finishes.
A loss noticed during step k reaches the agents with tick k+2 instead of k+1."""


def run_coordinator(
    mission: Mission,
    keys: Keys,
    bus: BusConfig,
    realtime: bool = False,
    on_step: Callable[[int], None] | None = None,
    wait_for: Collection[str] = (),
) -> int:
    """``wait_for``: further liveliness keys to wait for before the clock starts (the recorder's).

    An agent whose liveliness token disappears, or that reports no step done for
    ``network.agent_silence_s``, is lost: later ticks leave it out of ``active`` and the clock
    stops waiting for it."""
    agents = mission.chain_order()
    dt = mission.timing.control_dt_s
    commander = Commander(mission)
    alive = set(agents)
    lost: list[dict] = []
    with Node("coordinator", COORDINATOR_ID, keys, bus) as node:
        node.subscribe(keys.done())
        node.subscribe(keys.truth())
        node.announce()
        done: dict[int, set[str]] = {}

        last_heard = {agent_id: time.monotonic() for agent_id in agents}
        """Wall-clock time (monotonic) of each agent's last ``done`` or true state."""
        last_step = {agent_id: -1 for agent_id in agents}
        started_step: dict[int, set[str]] = {}
        """Step → agents whose true state of that step came (they started it)."""
        silence_s = mission.network.agent_silence_s

        def lose(agent_id: str, step: int, t: float, reason: str) -> None:
            if agent_id in alive:
                alive.discard(agent_id)
                lost.append({"agent": agent_id, "step": step, "t": t, "reason": reason})
                print(f"coordinator: {agent_id} lost at t = {t:.1f} s ({reason})", file=sys.stderr)

        def handle(got: tuple[str, object], step: int, t: float) -> None:
            key, message = got
            if isinstance(message, LivelinessChange):
                if not message.alive:
                    lose(Keys.last_chunk(key), step, t, "liveliness token gone")
            elif isinstance(message, wire.Done) and message.sender in agents:
                finished(message.sender, message.step)
            elif isinstance(message, wire.Truth) and message.sender in agents:
                started_step.setdefault(message.step, set()).add(message.sender)
                last_heard[message.sender] = time.monotonic()
                if message.finished_previous:  # lockstep: step k+1's true state says k is done
                    finished(message.sender, message.step - 1)

        def finished(agent_id: str, step: int) -> None:
            done.setdefault(step, set()).add(agent_id)
            last_heard[agent_id] = time.monotonic()
            last_step[agent_id] = max(last_step[agent_id], step)

        def silent(step: int) -> list[str]:
            """Agents alive by their token but silent too long: lockstep, for ``silence_s`` of
            wall time; real time, for that long of mission time. In lockstep an agent that has
            started the step (its true state came) waits for the others' broadcasts, so it only
            counts once another agent has finished the step."""
            now = time.monotonic()
            if realtime:
                return [a for a in alive if (step - last_step[a]) * dt > silence_s]
            finished = done.get(step, set())
            return [
                a
                for a in alive
                if a not in finished
                and now - last_heard[a] > silence_s
                and (a not in started_step.get(step, set()) or bool(finished & alive))
            ]

        def tick(k: int, t: float) -> None:
            active = tuple(a for a in agents if a in alive)
            node.put(keys.tick, wire.Tick(COORDINATOR_ID, k, t, commander.sent, active=active))

        latest = (0, 0.0)
        """The step and time [s] of the last tick sent."""
        stopped_early: str | None = None
        try:
            expected = {keys.alive("agent", a) for a in agents} | {keys.alive("emulator", EMULATOR_ID)}
            expected |= set(wait_for)
            preparing = {keys.alive("agent", a): keys.starting("agent", a) for a in agents}
            node.wait_for_tokens(
                expected, STARTUP_TIMEOUT_S, preparing=preparing, prepare_timeout_s=PREPARE_TIMEOUT_S
            )
            node.watch_liveliness(keys.alive("agent"))
            started = time.monotonic()
            last_heard.update({agent_id: started for agent_id in agents})

            def wait_done(j: int) -> None:
                """Lockstep: until every live agent has reported step j done."""
                deadline = time.monotonic() + STEP_TIMEOUT_S
                t_j = j * dt
                while not alive <= done.get(j, set()):
                    got = node.next_message(0.2)
                    before = len(alive)
                    while got is not None:  # everything that has come, before judging silence
                        handle(got, j, t_j)
                        got = node.next_message(0.0)
                    for agent_id in silent(j):
                        lose(agent_id, j, t_j, f"silent for {silence_s:g} s")
                    if len(alive) < before:
                        # The last tick again, with the smaller team: the emulator may be waiting
                        # for the lost one's state (agents take a repeated tick as stale). The
                        # others were waiting for it too: their silence starts again now.
                        tick(*latest)
                        last_heard.update({a: time.monotonic() for a in alive})
                    if time.monotonic() > deadline:
                        missing = sorted(alive - done.get(j, set()))
                        raise Stopped(f"coordinator: step {j} not done by {missing}")
                done.pop(j, None)
                started_step.pop(j, None)
                if on_step is not None:
                    on_step(j)

            for k in range(mission.n_steps):
                t = k * dt
                command = commander.command(k, t)
                if command is not None:
                    node.put(keys.command(mission.head), command)
                elif commander.stopped is not None and commander.stopped["step"] == k:
                    print(f"coordinator: commands stop at t = {t:.1f} s (drop-coordinator)", file=sys.stderr)
                tick(k, t)
                latest = (k, t)
                # An agent's silence in a lockstep step is counted from the step's tick: waiting
                # for the tick is not silence.
                ticked = time.monotonic()
                last_heard.update({a: max(last_heard[a], ticked) for a in alive})
                if realtime:
                    wake = started + (k + 1) * dt
                    while time.monotonic() < wake:
                        got = node.next_message(max(0.0, wake - time.monotonic()))
                        if got is not None:
                            handle(got, k, t)
                    for agent_id in silent(k):
                        lose(agent_id, k, t, f"no step done for {silence_s:g} s")
                    continue
                if k >= LOCKSTEP_LEAD:
                    wait_done(k - LOCKSTEP_LEAD)
            if not realtime:
                for j in range(max(0, mission.n_steps - LOCKSTEP_LEAD), mission.n_steps):
                    wait_done(j)
            reached = mission.n_steps
        except Stopped as reason:
            print(f"coordinator: stopping: {reason}", file=sys.stderr)
            # Stopped early (SIGTERM, SIGINT, a step never done): the clock stops at the last
            # step it ticked, which is not complete. In real time a vehicle late by then
            # records as missed only the steps before it; in lockstep none (agents.process).
            reached = latest[0]
            stopped_early = str(reason)
        node.put(keys.tick, wire.Tick(COORDINATOR_ID, reached, reached * dt, stop=True))
        stats = {
            "steps": reached,
            "stopped_early": stopped_early,
            "commands_sent": commander.sent,
            "lost": lost,
            "events": [commander.stopped] if commander.stopped else [],
            "dropped": dict(node.dropped),
        }
        node.put(keys.stats("coordinator", COORDINATOR_ID), wire.Stats(COORDINATOR_ID, 0, 0.0, stats))
        time.sleep(0.2)
    return 0
