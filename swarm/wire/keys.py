"""The key-expression layout of a run, in one place.

Every key starts with ``swarm/<run_id>/`` so that two runs on one machine never hear each other.

    swarm/<run>/clock/tick              coordinator → all      Tick: step k may start (lockstep), world truth
    swarm/<run>/clock/done/<id>         agent → coordinator    Done: agent finished step k (lockstep:
                                                               the last step; before, truth k+1 says it)
    swarm/<run>/cmd/<id>                coordinator → head     Command: reference + formation schedule
    swarm/<run>/acoustic/tx/<id>        agent → emulator       Broadcast (the acoustic transmission)
    swarm/<run>/acoustic/rx/<id>        emulator → agent       Delivery: what reached agent <id>
    swarm/<run>/truth/<id>              agent → emulator,      Truth: true state (simulation only)
                                        coordinator
    swarm/<run>/telemetry/<id>          agent → launcher       Telemetry: one time-series row
    swarm/<run>/stats/<role>/<id>       Stats: a process's counters when it ends
    swarm/<run>/alive/<role>/<id>       liveliness token of every process
    swarm/<run>/recorder/summary        launcher → recorder    summary.json, to attach to run.mcap

An agent subscribes only to its own ``acoustic/rx``, its ``cmd`` and the clock: the emulator is
the only path between agents.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "swarm"

COORDINATOR_ID = "coordinator"
EMULATOR_ID = "emulator"
RECORDER_ID = "recorder"
LAUNCHER_ID = "launcher"
"""The runtime's own processes: their ids in keys, logs and credentials (no vehicle may take one)."""
RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
TICK_PATH = "clock/tick"
"""The tick's key below ``swarm/<run>/``; also its channel's topic in run.mcap, whose channels are
named by their key below that prefix (``swarm.runtime.recorder``)."""


@dataclass(frozen=True)
class Keys:
    run_id: str

    def __post_init__(self) -> None:
        if not RUN_ID_PATTERN.match(self.run_id):
            raise ValueError(f"run id {self.run_id!r}: use 1-64 letters, digits, '-' or '_'")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    @property
    def tick(self) -> str:
        return f"{self.prefix}/{TICK_PATH}"

    def done(self, agent_id: str = "*") -> str:
        return f"{self.prefix}/clock/done/{agent_id}"

    def command(self, agent_id: str) -> str:
        return f"{self.prefix}/cmd/{agent_id}"

    def tx(self, agent_id: str = "*") -> str:
        return f"{self.prefix}/acoustic/tx/{agent_id}"

    def rx(self, agent_id: str = "*") -> str:
        return f"{self.prefix}/acoustic/rx/{agent_id}"

    def truth(self, agent_id: str = "*") -> str:
        return f"{self.prefix}/truth/{agent_id}"

    def telemetry(self, agent_id: str = "*") -> str:
        return f"{self.prefix}/telemetry/{agent_id}"

    def stats(self, role: str = "*", process_id: str = "*") -> str:
        return f"{self.prefix}/stats/{role}/{process_id}"

    @property
    def recorder_summary(self) -> str:
        """Where the launcher hands the finished summary.json to the recorder (raw JSON bytes;
        empty: no summary is coming)."""
        return f"{self.prefix}/recorder/summary"

    def alive(self, role: str = "*", process_id: str = "*") -> str:
        return f"{self.prefix}/alive/{role}/{process_id}"

    def starting(self, role: str = "*", process_id: str = "*") -> str:
        """The liveliness token of a process that has started but is still preparing (an agent
        building or compiling its solvers), before its ``alive`` token. Under ``alive/``, one
        level deeper than the ``alive`` tokens, so that ``alive()`` does not match it."""
        return f"{self.prefix}/alive/starting/{role}/{process_id}"

    @staticmethod
    def last_chunk(key: str) -> str:
        """The id at the end of a key such as ``.../acoustic/tx/auv2``."""
        return str(key).rsplit("/", 1)[-1]
