"""The single-process driver: every agent, its plant and the channel, stepped in one loop.

Information moves exactly as in the networked runtime (``docs/deployment.md``, lockstep): at
step k every agent transmits (its state at t_k and the formation vectors it relays), the channel
delivers, every agent reads its deliveries, decides, and its plant integrates to t_{k+1}.
Messages go through the wire encoding both ways, so both drivers see the same numbers.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from agents.agent import AuvAgent, Decision, sense_obstacles
from agents.vehicle.model import INPUT_NAMES, STATE_NAMES, VehicleModel
from link_emulator.channel import AcousticChannel
from swarm import wire
from swarm.mission import Mission, dump_mission, load_mission
from swarm.results import TimeSeriesWriter
from swarm.sim.commander import Commander
from swarm.sim.plant import Plant
from swarm.sim.world import PlantPeriodGauge, obstacles_at, ocean_current_for
from swarm.wire.acoustic import PayloadCodec
from swarm.wire.keys import COORDINATOR_ID

ProgressCallback = Callable[[int, int, float], None]
"""Called after each step with (step done, total steps, wall seconds so far)."""


def telemetry_row(
    step: int, t: float, state: np.ndarray, decision: Decision, plant: Plant, gauge: PlantPeriodGauge
) -> dict[str, float | str]:
    """One time-series row (columns: ``swarm.results.AGENT_COLUMNS``): step k at mission time t [s]
    with the true state ξ_k (12,), once ``plant.make_step`` has flown the period to t_{k+1}, which
    ``gauge`` measures at the plant's resolution."""
    clearance, deviation = gauge.measure(t, state[:3], plant)
    row: dict[str, float | str] = {"step": step, "t": t}
    row.update({name: float(v) for name, v in zip(STATE_NAMES, state, strict=True)})
    row.update({f"target_{name}": float(v) for name, v in zip(STATE_NAMES, decision.target, strict=True)})
    row.update({f"tau_{name}": float(v) for name, v in zip(INPUT_NAMES, decision.tau, strict=True)})
    row.update({f"applied_{name}": float(v) for name, v in zip(INPUT_NAMES, plant.applied_tau, strict=True)})
    current = plant.current.velocity_ned
    row.update(
        {
            "leader": decision.leader,
            "s_v": decision.step.clf_slack,
            "s_h_min": decision.step.cbf_slack_min,
            "solve_ms": decision.step.solve_ms,
            "iterations": decision.step.iterations,
            "status": decision.step.status,
            "fallback": int(decision.step.fallback),
            "filter_active": int(decision.filter_active),
            "saturated": int(plant.saturated),
            "mode": decision.mode,
            "current_est_n": float(decision.current_estimate_ned[0]),
            "current_est_e": float(decision.current_estimate_ned[1]),
            "current_est_d": float(decision.current_estimate_ned[2]),
            "current_n": float(current[0]),
            "current_e": float(current[1]),
            "current_d": float(current[2]),
            "leader_msg_age_s": decision.leader_message_age_s,
            "obstacle_clearance_plant_m": clearance,
            "chord_deviation_m": deviation,
        }
    )
    return row


@dataclass
class SimulationResult:
    out_dir: Path
    steps: int
    wall_s: float
    links: dict[str, dict[str, float | int]]
    """Per-link counters of the channel ("sender->receiver" → sent, delivered, drops, delays)."""
    briefing_ms: dict[str, float] = field(default_factory=dict)
    """Agent id → wall time of its converged solve before the mission clock started [ms]."""
    internal_solve_ms: dict[str, list[float]] = field(default_factory=dict)
    """Agent id → the solver's own time of each step [ms], where a solver path reports one apart
    from its whole step (``acados``: acados' ``time_tot``)."""
    stopped: bool = False
    """``stop`` ended the flight before the steps asked for: ``steps`` were flown."""
    codec: dict[str, object] = field(default_factory=dict)
    """The acoustic codec's counters (clamped values by field, refused frames); empty with msgpack."""


def simulate(
    mission: Mission,
    out_dir: Path,
    mission_path: Path | None = None,
    progress: ProgressCallback | None = None,
    steps: int | None = None,
    on_step: Callable[[int, float, dict[str, dict]], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> SimulationResult:
    """Fly the mission (``steps`` control steps, default all) and write its time series to
    ``out_dir``. ``on_step(k, t, rows)`` is given each step's telemetry rows by agent (what
    ``swarm simulate --live`` draws). ``stop()`` is asked before each step (and each vehicle's
    first solve): once it is true no further step is flown, the one under way being finished by
    every vehicle, so the time series hold whole steps of the whole team (Ctrl-C:
    ``swarm.runtime.interrupt``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_run_mission(mission, mission_path, out_dir)
    model = VehicleModel()
    dt = mission.timing.control_dt_s
    order = mission.chain_order()
    agents = {agent_id: AuvAgent(mission, agent_id, model) for agent_id in order}
    plants = {
        agent_id: Plant(
            model,
            np.concatenate(
                [mission.vehicle(agent_id).initial_pose, mission.vehicle(agent_id).initial_velocity]
            ),
            dt,
            mission.timing.plant_dt_s,
            ocean_current_for(mission, index),
        )
        for index, agent_id in enumerate(order)
    }
    if mission.process_faults():
        labels = [f.label() for f in mission.process_faults()]
        raise ValueError(f"faults {labels} act on processes: run this mission with `swarm run`")
    channel = AcousticChannel.for_mission(mission)
    codec = PayloadCodec(mission)
    """The channel's payloads: encoded for every sender, decoded for every receiver (the codec
    keeps each side's state apart, as the emulator and the agent processes do)."""
    commander = Commander(mission)
    gauge = PlantPeriodGauge(mission)
    n_steps = mission.n_steps if steps is None else min(steps, mission.n_steps)
    for agent_id in order:
        if stop is not None and stop():
            break
        agents[agent_id].prepare()  # a first run compiles here, for minutes (Ctrl-C stops that)
        if stop is not None and stop():
            break
        initial = plants[agent_id].state.copy()
        agents[agent_id].brief(
            initial, sense_obstacles(obstacles_at(mission, 0.0), initial[:3], mission.sensing_range_m)
        )
    started = time.perf_counter()
    flown = 0
    with TimeSeriesWriter(out_dir, order, len(mission.obstacles)) as writer:
        for k in range(n_steps):
            if stop is not None and stop():
                break
            t = k * dt
            states = {agent_id: plants[agent_id].state.copy() for agent_id in order}
            transmissions = {
                agent_id: codec.encode(agents[agent_id].transmit(k, t, states[agent_id]))
                for agent_id in order
                if agents[agent_id].transmits_at(k)
            }
            channel.transmit(t, transmissions, {agent_id: states[agent_id][:3] for agent_id in order})
            inbox = channel.due(t)
            command = commander.command(k, t)
            if command is not None:
                inbox[mission.head].append((COORDINATOR_ID, wire.encode(command)))
            world = obstacles_at(mission, t)
            writer.add_obstacle_row(k, t, [(ob.position, ob.radius) for ob in world])
            rows = {}
            for agent_id in order:
                agent = agents[agent_id]
                agent.receive(_decoded(codec, agent_id, inbox[agent_id], k))
                sensed = sense_obstacles(world, states[agent_id][:3], mission.sensing_range_m)
                decision = agent.act(k, t, states[agent_id], sensed)
                plants[agent_id].make_step(decision.tau)
                rows[agent_id] = telemetry_row(k, t, states[agent_id], decision, plants[agent_id], gauge)
                writer.add_agent_row(agent_id, rows[agent_id])
            flown = k + 1
            if on_step is not None:
                on_step(k, t, rows)
            if progress is not None:
                progress(k + 1, n_steps, time.perf_counter() - started)
    wall_s = time.perf_counter() - started
    briefing = {agent_id: agents[agent_id].briefing_ms for agent_id in order}
    internal = {
        agent_id: list(agents[agent_id].controller.internal_solve_ms)
        for agent_id in order
        if agents[agent_id].prepared and hasattr(agents[agent_id].controller, "internal_solve_ms")
    }
    return SimulationResult(
        out_dir,
        flown,
        wall_s,
        channel.link_summary(),
        briefing,
        internal,
        codec=codec.stats(),
        stopped=flown < n_steps,
    )


def _decoded(
    codec: PayloadCodec, receiver: str, items: list[tuple[str, bytes]], step: int
) -> list[wire.Message]:
    """The messages in one agent's deliveries: the coordinator's in the runtime's msgpack, the
    vehicles' through the payload codec (a transmission with no state in it yields none)."""
    messages: list[wire.Message] = []
    for sender, payload in items:
        if sender == COORDINATOR_ID:
            messages.append(wire.decode(payload))
            continue
        decoded = codec.decode(receiver, sender, payload, step)
        if decoded is not None:
            messages.append(decoded)
    return messages


def write_run_mission(mission: Mission, mission_path: Path | None, out_dir: Path) -> None:
    """The run's own copy of its mission: the file as written (comments kept) when it is the
    mission that ran and stands alone, the effective mission otherwise (overrides applied, the
    file it ``extends`` merged in)."""
    target = out_dir / "mission.yaml"
    standalone = mission_path is not None and "extends" not in (
        yaml.safe_load(mission_path.read_text()) or {}
    )
    if mission_path is not None and standalone and load_mission(mission_path) == mission:
        shutil.copyfile(mission_path, target)
    else:
        dump_mission(mission, target)
