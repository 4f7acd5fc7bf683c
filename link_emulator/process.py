"""The link emulator as an OS process (``swarm link-emulator``): the only path between agents.

It takes every acoustic transmission (``acoustic/tx/<id>``) and the senders' true positions
(``truth/<id>``), lets ``link_emulator.channel`` decide for every other agent whether and when it
arrives, and publishes each agent's deliveries on ``acoustic/rx/<id>`` once per step. In lockstep
it delivers step k as soon as every live agent's transmission and true state of step k are in,
without waiting for tick k (agents send them the moment they finish step k−1); the ticks then
only narrow the team and stop the run. On a link with delays it delivers a step ahead: nothing
sent at step k can arrive by t_k (``channel.MIN_DELAY_S``), so step k+1's deliveries go out as
soon as step k's transmissions are in, while the vehicles compute step k, and the emulator's
round trip leaves the lockstep step's critical path. In real time it works on every tick with
what has arrived. A transmission whose payload is not a valid broadcast from the agent its key
names is dropped and counted.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from link_emulator.channel import AcousticChannel
from swarm import wire
from swarm.mission import Mission
from swarm.runtime.bus import BusConfig
from swarm.runtime.node import LivelinessChange, Node, Stopped
from swarm.wire.acoustic import PayloadCodec
from swarm.wire.keys import EMULATOR_ID, Keys

STEP_TIMEOUT_S = 120.0


def run_link_emulator(mission: Mission, keys: Keys, bus: BusConfig, realtime: bool = False) -> int:
    agents = mission.chain_order()
    channel = AcousticChannel.for_mission(mission)
    codec = PayloadCodec(mission)
    """Encodes what goes on the air: each sender's broadcast as the channel's payload."""
    transmissions: dict[int, dict[str, bytes]] = {}
    truths: dict[int, dict[str, np.ndarray]] = {}
    expected_tx: dict[int, set[str]] = {}
    latest_positions: dict[str, np.ndarray] = {}
    tx_times: dict[int, float] = {}
    step_times: dict[int, float] = {}
    """Step → its mission time [s], from the true states (lockstep steps start without a tick)."""
    clock_started = False
    """Whether a tick has come: before it the vehicles may still be preparing (compiling their
    solvers, for minutes), and the coordinator's start-up limits apply, not a step's."""
    with Node("emulator", EMULATOR_ID, keys, bus) as node:
        node.subscribe(keys.tick)
        node.subscribe(keys.tx())
        node.subscribe(keys.truth())
        node.watch_liveliness(keys.alive("agent"))
        node.announce()
        ticks: list[wire.Tick] = []

        def pump(timeout_s: float) -> bool:
            got = node.next_message(timeout_s)
            if got is None:
                return False
            key, message = got
            source = Keys.last_chunk(key)
            if isinstance(message, LivelinessChange):
                if not message.alive:
                    # A vehicle gone mid-step: its step will never complete; stop waiting for it
                    # now rather than at the coordinator's next tick.
                    active.discard(source)
            elif isinstance(message, wire.Tick) and key == keys.tick:
                nonlocal clock_started
                clock_started = True
                ticks.append(message)
                if message.active:
                    # At once, not when the tick's turn comes: a repeated tick of the step being
                    # waited for tells that a vehicle in it is lost.
                    active.intersection_update(message.active)
            elif isinstance(message, wire.Broadcast) and key == keys.tx(source):
                if source not in agents or message.sender != source:
                    node.count_dropped("broadcast from an unknown or forged sender")
                else:
                    transmissions.setdefault(message.step, {})[source] = codec.encode(message)
                    tx_times[message.step] = message.t
            elif isinstance(message, wire.Truth) and key == keys.truth(source) and source in agents:
                truths.setdefault(message.step, {})[source] = np.asarray(message.state)
                step_times[message.step] = message.t
                if message.transmitted:
                    expected_tx.setdefault(message.step, set()).add(source)
                latest_positions[source] = np.asarray(message.state[:3])
            else:
                node.count_dropped("unexpected message")
            return True

        active = set(agents)
        """The agents whose step the emulator waits for: narrowed, never widened, by a lost
        liveliness token and by each tick's ``active`` as they arrive."""
        last_step = -1

        def complete(step: int) -> bool:
            # Every live agent's true state (at least one), and the transmission of every agent
            # whose state says it sent one.
            states = set(truths.get(step, {}))
            return (
                bool(states)
                and active <= states
                and expected_tx.get(step, set()) <= set(transmissions.get(step, {}))
            )

        def stopping() -> bool:
            return any(tick.stop for tick in ticks)

        def publish(step: int, t: float) -> None:
            """Every agent's deliveries of ``step``: what has arrived by its time ``t`` [s]."""
            due = channel.due(t)
            for receiver in agents:
                items = tuple(due.get(receiver, []))
                node.put(keys.rx(receiver), wire.Delivery(EMULATOR_ID, step, t, receiver, items))

        ahead = not realtime and channel.link.has_delay
        """Lockstep on a link with delays: step k+1 is delivered once step k is in."""
        dt = mission.timing.control_dt_s

        try:
            while True:
                if realtime:
                    while not ticks:
                        pump(STEP_TIMEOUT_S)
                    tick = ticks.pop(0)
                    if tick.stop:
                        break
                    if tick.step <= last_step:
                        continue  # a repeated tick
                    while pump(0.0):
                        pass
                    step_now, t_now = tick.step, tick.t
                else:
                    step_now = last_step + 1
                    while not stopping() and not complete(step_now):
                        if not pump(STEP_TIMEOUT_S) and clock_started:
                            raise Stopped(f"emulator: step {step_now} never completed")
                    if stopping():
                        break
                    ticks.clear()  # in lockstep a tick only narrows the team (done in pump)
                    t_now = step_times[step_now]
                last_step = step_now
                if ahead and step_now == 0:
                    publish(0, t_now)  # nothing sent before step 0: its deliveries are empty
                for step in sorted(s for s in set(transmissions) | set(truths) if s <= step_now):
                    step_truths = truths.pop(step, {})
                    step_times.pop(step, None)
                    expected_tx.pop(step, None)
                    sent = transmissions.pop(step, {})
                    if sent:
                        positions = {**latest_positions, **{a: s[:3] for a, s in step_truths.items()}}
                        ordered = {a: sent[a] for a in agents if a in sent}
                        try:
                            channel.transmit(tx_times.pop(step, t_now), ordered, positions)
                        except ValueError as exc:  # a step the channel cannot take: drop it, count it
                            node.count_dropped(f"channel refused step: {exc}")
                if not ahead:
                    publish(step_now, t_now)
                elif step_now + 1 < mission.n_steps:
                    publish(step_now + 1, (step_now + 1) * dt)
        except Stopped as reason:
            print(f"emulator: stopping: {reason}", file=sys.stderr)
        stats = {"links": channel.link_summary(), "dropped": dict(node.dropped), "codec": codec.stats()}
        node.put(keys.stats("emulator", EMULATOR_ID), wire.Stats(EMULATOR_ID, 0, 0.0, stats))
        time.sleep(0.2)
    return 0
