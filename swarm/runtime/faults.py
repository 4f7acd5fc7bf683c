"""Fault injection on processes, and the run's account of every fault.

The faults of a mission (``swarm.mission.FaultSpec``) act where they would at sea:
- ``kill`` and ``freeze`` on a vehicle's computer: the launcher signals the agent's process by pid
  (``ProcessFaults``), at the mission time the agents' telemetry has reached;
- ``link-down`` in the acoustic channel (``link_emulator.channel``: ``dropped_outage``);
- ``solver-fail`` in the vehicle's controller (``agents.control.injection``: the solve is
  skipped and the step takes the fallback, outcome ``StepOutcome.INJECTED_FAILURE``);
- ``drop-coordinator`` in the base computer (``swarm.runtime.coordinator.Commander``: no command after it).

``fault_report`` gathers, for the summary, what was seen of each fault in the processes' counters
and the time series.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from typing import Any

import numpy as np

from agents.control.outcome import StepOutcome
from swarm.mission import PROCESS_FAULT_KINDS, FaultSpec, Mission
from swarm.runtime.spawner import Child


class ProcessFaults:
    """The launcher's part: SIGKILL for ``kill``; SIGSTOP, then SIGCONT ``duration_s`` seconds of
    wall time later, for ``freeze`` (in lockstep the mission clock waits for a frozen vehicle)."""

    def __init__(self, mission: Mission, children: dict[str, Child]) -> None:
        self.pending = sorted(mission.process_faults(), key=lambda f: f.at_s)
        self.children = children
        self.killed: set[str] = set()
        self.frozen: dict[str, float] = {}
        """Agent id → wall-clock time (monotonic) to continue it."""
        self.log: list[dict[str, Any]] = []

    def poll(self, mission_t: float) -> None:
        """Inject what is due at mission time ``mission_t`` [s]; continue what has served its time."""
        now = time.monotonic()
        for agent_id, until in list(self.frozen.items()):
            if now >= until:
                self._signal(agent_id, signal.SIGCONT)
                del self.frozen[agent_id]
                self.log.append({"fault": "freeze", "agent": agent_id, "event": "continued", "t": mission_t})
        while self.pending and self.pending[0].at_s <= mission_t + 1e-9:
            fault = self.pending.pop(0)
            agent_id = str(fault.agent)
            if agent_id in self.killed:
                continue
            if fault.kind == "kill":
                self._signal(agent_id, signal.SIGKILL)
                self.killed.add(agent_id)
                self.frozen.pop(agent_id, None)
            else:
                self._signal(agent_id, signal.SIGSTOP)
                self.frozen[agent_id] = now + float(fault.duration_s or 0.0)
            self.log.append({"fault": fault.label(), "agent": agent_id, "event": "injected", "t": mission_t})
            print(f"run: {fault.label()} injected at t = {mission_t:.1f} s", file=sys.stderr)

    def release(self) -> None:
        """Continue every frozen process (before the launcher stops them all)."""
        for agent_id in list(self.frozen):
            self._signal(agent_id, signal.SIGCONT)
        self.frozen.clear()

    def _signal(self, agent_id: str, signum: int) -> None:
        proc = self.children.get(agent_id)
        if proc is not None and proc.poll() is None:
            os.kill(proc.pid, signum)


def fault_report(
    mission: Mission, process_stats: dict[str, dict], injected: list[dict[str, Any]], agents: dict
) -> list[dict[str, Any]]:
    """One entry per mission fault: what it is and what the run saw of it.

    ``process_stats``: role/id → the counters each process reported; ``injected``: the
    launcher's log; ``agents``: the run's time series (agent id → column → array)."""
    coordinator = process_stats.get("coordinator/coordinator", {})
    links = process_stats.get("emulator/emulator", {}).get("links", {})
    lost = {entry["agent"]: entry for entry in coordinator.get("lost", [])}
    report = []
    for fault in mission.faults:
        entry: dict[str, Any] = {"fault": fault.label(), **fault.model_dump(mode="json", exclude_none=True)}
        entry["seen"] = _seen(fault, coordinator, links, lost, injected, agents)
        report.append(entry)
    return report


def _seen(
    fault: FaultSpec,
    coordinator: dict,
    links: dict,
    lost: dict,
    injected: list[dict[str, Any]],
    agents: dict,
) -> dict[str, Any]:
    if fault.kind in PROCESS_FAULT_KINDS:
        events = [e for e in injected if e["agent"] == fault.agent]
        seen: dict[str, Any] = {"launcher": events}
        if fault.kind == "kill":
            seen["coordinator_lost_at_s"] = lost.get(fault.agent, {}).get("t")
        return seen
    if fault.kind == "link-down" and fault.link is not None:
        a, b = fault.link
        return {f"{x}->{y}": links.get(f"{x}->{y}", {}).get("dropped_outage") for x, y in ((a, b), (b, a))}
    if fault.kind == "solver-fail":
        columns = agents.get(fault.agent, {})
        status = columns.get("status", np.array([]))
        outcomes = [StepOutcome.of(str(s)) for s in status]
        failed = np.array([outcome is StepOutcome.INJECTED_FAILURE for outcome in outcomes], dtype=bool)
        times = columns.get("t", np.array([]))[failed]
        return {
            "steps_failed": int(np.count_nonzero(failed)),
            "first_t": float(times[0]) if len(times) else None,
            "last_t": float(times[-1]) if len(times) else None,
        }
    drops = [e for e in coordinator.get("events", []) if e.get("kind") == "drop-coordinator"]
    return {
        "commands_stopped_at_s": drops[0]["t"] if drops else None,
        "commands_sent": coordinator.get("commands_sent"),
    }
