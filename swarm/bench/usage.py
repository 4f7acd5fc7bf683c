"""What a command's whole process tree used while it ran, read from Linux's ``/proc``: CPU time and
voluntary context switches.

``swarm run`` is several processes (the launcher, which hosts the router, the coordinator, the
link emulator, the recorder, one per vehicle, the plot workers), some of them forked from a fork
server that the launcher does not wait for, so the operating system's accounting of a command's
children (``getrusage``) misses most of them. ``TreeUsage`` instead walks the command's process
tree every ``interval_s`` and keeps each thread's last reading.

A voluntary context switch is a thread going to sleep to wait for something: a message, a lock,
the GIL. Each message between processes costs several (the sender's transmit thread, the router's
threads, the receiver's), so their count is the figure that shows what the runtime's messaging
costs, and, unlike a time, it does not change with the host's speed.

The figures are a little low: a thread's CPU time and switches after its last reading (at most
``interval_s`` before it ended) are not counted. Elsewhere than on Linux there is no ``/proc``, and
``TreeUsage.figures`` gives None.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

PROC = Path("/proc")
SAMPLE_EVERY_S = 0.1
_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass(frozen=True)
class UsageFigures:
    cpu_s: float
    """CPU time, user and system, of every thread of every process of the tree [s]."""
    voluntary_switches: int
    """Voluntary context switches of every thread of every process of the tree."""
    processes: int
    """Processes seen in the tree, the command's own included."""


def _children(pid: int) -> list[int]:
    found: list[int] = []
    try:
        for task in (PROC / str(pid) / "task").iterdir():
            found += [int(child) for child in (task / "children").read_text().split()]
    except OSError:  # the process has ended meanwhile
        pass
    return found


def _thread_reading(task: Path) -> tuple[float, int] | None:
    """(CPU time [s], voluntary context switches) of one thread; None if it has ended."""
    try:
        stat = (task / "stat").read_text()
        status = (task / "status").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()  # the name, in parentheses, may hold spaces
    cpu_s = (int(fields[11]) + int(fields[12])) / _TICKS_PER_S  # utime, stime
    switches = 0
    for line in status.splitlines():
        if line.startswith("voluntary_ctxt_switches:"):
            switches = int(line.split()[1])
            break
    return cpu_s, switches


class TreeUsage:
    """Sample the process tree under ``root_pid`` in a thread of its own from ``start`` to
    ``stop``; ``figures`` then sums every thread's last reading."""

    def __init__(self, root_pid: int, interval_s: float = SAMPLE_EVERY_S) -> None:
        self.root_pid = root_pid
        self.interval_s = interval_s
        self._last: dict[tuple[int, int], tuple[float, int]] = {}
        self._processes: set[int] = set()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._sample_until_stopped, name="tree-usage", daemon=True)
        self.available = (PROC / "self" / "task").is_dir()

    def start(self) -> TreeUsage:
        if self.available:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._done.set()
        if self._thread.is_alive():
            self._thread.join()

    def sample(self) -> None:
        """Read every thread of every process now in the tree."""
        pending = [self.root_pid]
        while pending:
            pid = pending.pop()
            self._processes.add(pid)
            pending += _children(pid)
            try:
                tasks = list((PROC / str(pid) / "task").iterdir())
            except OSError:
                continue
            for task in tasks:
                reading = _thread_reading(task)
                if reading is not None:
                    self._last[(pid, int(task.name))] = reading

    def _sample_until_stopped(self) -> None:
        while not self._done.is_set():
            self.sample()
            self._done.wait(self.interval_s)

    def figures(self) -> UsageFigures | None:
        if not self.available or not self._last:
            return None
        return UsageFigures(
            cpu_s=sum(cpu for cpu, _ in self._last.values()),
            voluntary_switches=sum(switches for _, switches in self._last.values()),
            processes=len(self._processes),
        )
