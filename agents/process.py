"""One AUV as an OS process on the Zenoh network (``swarm agent``).

Owns the vehicle's plant (the truth simulation) and its ``AuvAgent``. Each control step, on the
coordinator's tick: publish the true state (simulation only) and the acoustic broadcast, read
what the link emulator delivered, decide, integrate the plant, publish ``done`` and telemetry
(in lockstep, step k+1's true state, sent at once, says that step k is done, but for the last;
step k's telemetry row goes out with step k+2's state, in one batch, and the last row at once).

Lockstep: the step waits for its delivery, so a run is deterministic. The true state and the
broadcast of step k+1 go out as soon as step k is done (the plant is then at t_{k+1}), before
tick k+1: the emulator's round trip then overlaps the coordinator's instead of following it. They
are what the vehicle would send on the tick, unless the tick brings a smaller team (a vehicle
lost): the team change is then taken on the tick, and a re-attached follower's first relay is one
step older than it could be. The coordinator may tick step k+1 before every vehicle has done
step k (``swarm.runtime.coordinator.LOCKSTEP_LEAD``): ticks wait in the queue, in order. Real time: the
step runs on every tick with whatever has arrived; a tick that comes while the vehicle is still computing
is a deadline miss, and the plant keeps the last input meanwhile (a busy computer does not stop
the thrusters), so the plant stays on the mission clock.

The stop tick carries the step the clock reached: the mission's end, or where an interrupted
coordinator stopped. In lockstep the vehicle then stops at once, a step whose delivery it is
still waiting for unflown; in real time it records as missed only the steps before the stop
tick's, and none once it is itself asked to stop (SIGTERM, SIGINT). So no row is published for a
step that was not flown.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from agents.agent import AuvAgent, sense_obstacles
from agents.control.outcome import StepOutcome
from agents.vehicle.model import N_STATE, VehicleModel
from swarm import wire
from swarm.mission import Mission
from swarm.runtime.bus import BusConfig
from swarm.runtime.node import Node, Stopped
from swarm.sim.plant import Plant
from swarm.sim.simulate import telemetry_row
from swarm.sim.world import PlantPeriodGauge, obstacles_at, ocean_current_for
from swarm.wire.acoustic import PayloadCodec
from swarm.wire.keys import Keys
from swarm.wire.parts import Parts

STEP_TIMEOUT_S = 120.0
"""Lockstep: how long an agent waits for a tick or a delivery before it gives up."""


def compile_step_functions(mission: Mission, model: VehicleModel) -> list[str]:
    """Build into the solver cache (or find there) the compiled functions that every vehicle's
    step calls beside its controller: the plant's control period, the current estimator's
    prediction, the safety filter's barriers, HPIPM's stage-call helper, the QP assembly and the
    BLASFEO overrides.
    Returns their names; raises ``CompilationError`` for one that cannot be compiled
    (``swarm compile``)."""
    from agents.agent import cbf_slots
    from agents.compiled import blasfeo
    from agents.compiled.codegen import CompilationError
    from agents.control import hpipm, qp_assembly
    from agents.control.estimator import CurrentEstimator
    from agents.control.safety_filter import SafetyFilter

    dt = mission.timing.control_dt_s
    spec = mission.controller
    calls = {
        "plant": Plant(
            model, np.zeros(N_STATE), dt, mission.timing.plant_dt_s, ocean_current_for(mission, 0)
        )._period,
        "current estimator": CurrentEstimator(model, dt, mission.timing.plant_steps)._predict,
        "safety filter": SafetyFilter(
            model,
            dt,
            sum(cbf_slots(spec)),
            spec.force_limit_n,
            spec.torque_limit_nm,
            speed_limit_m_s=spec.linear_speed_limit_m_s,
        )._barriers,
    }
    names = []
    for role, call in calls.items():
        if not call.function.is_a("External"):
            raise CompilationError(f"the {role}'s {call.function.name()} could not be compiled (see the log)")
        names.append(call.function.name())
    hpipm.stage_calls_helper()
    qp_assembly.assembly_helper()
    blasfeo.overrides_helper()
    return [*names, hpipm.STAGE_CALLS_HELPER, qp_assembly.ASSEMBLY_HELPER, blasfeo.OVERRIDES_HELPER]


def run_agent(mission: Mission, agent_id: str, keys: Keys, bus: BusConfig, realtime: bool = False) -> int:
    order = mission.chain_order()
    if agent_id not in order:
        print(f"agent: no agent {agent_id!r} in mission {mission.name!r} ({order})", file=sys.stderr)
        return 2
    with Node("agent", agent_id, keys, bus) as node:
        # Started, not ready: the coordinator waits for a vehicle that is building its solver
        # (minutes, on a first run that compiles it) longer than for one that never started.
        node.announce_starting()
        model = VehicleModel()
        agent = AuvAgent(mission, agent_id, model, realtime=realtime)
        agent.prepare()
        spec = mission.vehicle(agent_id)
        dt = mission.timing.control_dt_s
        plant = Plant(
            model,
            np.concatenate([spec.initial_pose, spec.initial_velocity]),
            dt,
            mission.timing.plant_dt_s,
            ocean_current_for(mission, order.index(agent_id)),
        )
        # The converged first solve happens here, before the process reports ready: the mission
        # clock has not started yet.
        agent.brief(
            plant.state.copy(),
            sense_obstacles(obstacles_at(mission, 0.0), plant.state[:3], mission.sensing_range_m),
        )
        gauge = PlantPeriodGauge(mission)
        deadline_misses = 0
        codec = PayloadCodec(mission)
        """What the acoustic payloads are (msgpack or the acoustic codec); it holds, per sender, the
        formation entries heard, which the acoustic codec sends only when they change."""
        if node.stopping:
            return 0
        node.subscribe(keys.tick)
        node.subscribe(keys.rx(agent_id))
        node.subscribe(keys.command(agent_id))
        node.announce()
        ticks: list[wire.Tick] = []
        deliveries: dict[int, wire.Delivery] = {}
        parts: Parts[wire.Delivery] = Parts()
        """Split deliveries (``swarm.wire.parts``), by step, until every part is in."""
        commands: list[wire.Command] = []
        commands_received = 0
        last_tau = np.zeros(6)
        last_decision = None
        next_step = 0
        sent_step = -1
        """The last step whose true state and broadcast went out."""
        team: tuple[str, ...] = ()
        """The live team as the last tick gave it."""

        def send_step(k: int, t: float, finished_previous: bool = False) -> None:
            """Step k's true state and (when due) broadcast, the team updated first;
            ``finished_previous``: the true state also says that step k − 1 is done."""
            nonlocal sent_step
            state = plant.state.copy()
            agent.update_team(team, t, state)
            transmitting = agent.transmits_at(k)
            if transmitting:
                node.put(keys.tx(agent_id), agent.transmit(k, t, state))
            truth = wire.Truth(agent_id, k, t, tuple(state.tolist()), transmitting, finished_previous)
            node.put(keys.truth(agent_id), truth)
            sent_step = k

        def pump(timeout_s: float) -> bool:
            got = node.next_message(timeout_s)
            if got is None:
                return False
            key, message = got
            if isinstance(message, wire.Tick) and key == keys.tick:
                ticks.append(message)
            elif isinstance(message, wire.Delivery) and message.receiver == agent_id:
                try:
                    whole = parts.add(message.step, message)  # whole once every part is in
                except wire.WireError:
                    node.count_dropped("delivery parts that disagree")
                    whole = None
                if whole is not None:
                    deliveries[message.step] = whole
            elif isinstance(message, wire.Command):
                nonlocal commands_received
                commands.append(message)
                commands_received += 1
            else:
                node.count_dropped("unexpected kind on key")
            return True

        held_row: wire.Telemetry | None = None
        """Lockstep: step k's telemetry, held until the next state and broadcast this vehicle
        sends (step k+2's, after step k+1 is flown) and sent right after them. Zenoh
        sends puts made back to back as one batch, and on a busy machine each batch apart costs
        every process on its way a wake-up (the router's, the recorder's); the row is not on the
        lockstep's critical path, the next step's state is."""

        def send_held_row() -> None:
            nonlocal held_row
            if held_row is not None:
                node.put(keys.telemetry(agent_id), held_row)
                held_row = None

        try:
            while True:
                while not ticks:
                    # Before the first tick the others may still be preparing (compiling, for
                    # minutes): the coordinator's start-up limits apply then, and its stop tick
                    # ends the wait.
                    if not pump(STEP_TIMEOUT_S) and not realtime and sent_step >= 0:
                        raise Stopped(f"agent {agent_id}: no tick for {STEP_TIMEOUT_S} s")
                if realtime and len(ticks) > 1:
                    ticks = ticks[-1:]  # the steps skipped are recorded as missed below
                tick = ticks.pop(0)
                if tick.step < next_step and not tick.stop:
                    continue  # a repeated or stale tick
                if tick.stop and not realtime:
                    break  # lockstep: every step this vehicle flew is recorded; none is missed
                while next_step < tick.step and not node.stopping:  # real time: steps missed
                    missed_t = next_step * dt
                    missed_state = plant.state.copy()
                    plant.make_step(last_tau)
                    missed_status = StepOutcome.DEADLINE_MISS.status()
                    if last_decision is None:
                        held = agent.idle_decision(missed_state, missed_status)
                    else:
                        missed = dataclasses.replace(
                            last_decision.step, status=missed_status, fallback=True, solve_ms=0.0
                        )
                        held = dataclasses.replace(
                            last_decision, step=missed, leader_message_age_s=float("nan")
                        )
                    row = telemetry_row(next_step, missed_t, missed_state, held, plant, gauge)
                    node.put(keys.telemetry(agent_id), wire.Telemetry(agent_id, next_step, missed_t, row))
                    deadline_misses += 1
                    next_step += 1
                if tick.stop:
                    break
                k, t = tick.step, tick.t
                state = plant.state.copy()
                team_changed, team = tuple(tick.active) != team, tuple(tick.active)
                if sent_step != k:
                    send_step(k, t)
                elif team_changed:
                    agent.update_team(team, t, state)
                if not realtime:
                    while k not in deliveries or commands_received < (tick.commands if agent.is_head else 0):
                        if any(later.stop for later in ticks):
                            # The clock stopped early (the run was interrupted): this step is not
                            # flown, and its delivery may never come.
                            raise Stopped(f"agent {agent_id}: the clock stopped during step {k}")
                        if not pump(STEP_TIMEOUT_S):
                            raise Stopped(f"agent {agent_id}: no delivery for step {k}")
                else:
                    while pump(0.0):
                        pass
                messages: list[wire.Message] = []
                for step in sorted(s for s in deliveries if s <= k):
                    for _sender, payload in deliveries.pop(step).items:
                        try:
                            decoded = codec.decode(agent_id, _sender, payload, k)
                        except wire.WireError:
                            node.count_dropped("invalid acoustic payload")
                            continue
                        if decoded is not None:
                            messages.append(decoded)
                messages.extend(commands)
                commands.clear()
                agent.receive(messages)
                sensed = sense_obstacles(obstacles_at(mission, t), state[:3], mission.sensing_range_m)
                decision = agent.act(k, t, state, sensed)
                plant.make_step(decision.tau)
                last_tau = decision.tau
                last_decision = decision
                # ``done`` and the next step's state first: the next tick and delivery wait for
                # them, the time series does not. In lockstep the next step's true state says
                # ``done`` itself, but for the last step.
                next_step = k + 1
                if not realtime and next_step < mission.n_steps:
                    send_step(next_step, next_step * dt, finished_previous=True)
                else:
                    node.put(keys.done(agent_id), wire.Done(agent_id, k, t))
                send_held_row()  # step k − 1's, in the same burst as step k + 1's state
                row = telemetry_row(k, t, state, decision, plant, gauge)
                held_row = wire.Telemetry(agent_id, k, t, row)
                if realtime or next_step >= mission.n_steps:
                    send_held_row()
        except Stopped as reason:
            print(f"agent {agent_id}: stopping: {reason}", file=sys.stderr)
        finally:
            send_held_row()  # before the counters (they say how many rows were sent), and on an error
        stats = {
            "deadline_misses": deadline_misses,
            "messages_ignored": agent.messages_ignored,
            "dropped": dict(node.dropped),
            "solver_failures": agent.controller.failures,
            "briefing_ms": agent.briefing_ms,
            "first_solve_cached": agent.controller.first_solve_cached,
            "reconfigurations": agent.reconfigurations,
            "steps": next_step,
        }
        node.put(keys.stats("agent", agent_id), wire.Stats(agent_id, next_step, next_step * dt, stats))
        time.sleep(0.2)  # let the last puts leave before the session closes
    return 0
