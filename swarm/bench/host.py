"""Which machine a bench result comes from: CPU model, cores, Python, and a fixed pure-Python
calibration loop's time, so that figures from two machines, or one machine under two loads, can be
told apart.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any

CALIBRATION_ITERATIONS = 500_000
CALIBRATION_REPEATS = 5
CALIBRATION_RESULT = 39_698
"""What ``calibration_work()`` returns. Another value means the loop's work was changed, and its
times are no longer comparable with earlier ones."""


def calibration_work(iterations: int = CALIBRATION_ITERATIONS) -> int:
    """A fixed amount of pure-Python work (integer arithmetic, a dict store, a loop), the kind of
    interpreter work the runtime's own code does between the compiled calls; deterministic."""
    table: dict[int, int] = {}
    acc = 0
    for i in range(iterations):
        acc = (acc * 31 + i) % 1_000_003
        table[i & 1023] = acc
    return acc + len(table)


def calibration_ms(repeats: int = CALIBRATION_REPEATS) -> float:
    """The best of ``repeats`` timings [ms] of ``calibration_work()`` (perf_counter): how fast
    this interpreter, on this machine, under its present load, runs Python."""
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        done = calibration_work()
        best = min(best, time.perf_counter() - started)
        if done != CALIBRATION_RESULT:
            raise RuntimeError(f"calibration_work() returned {done}, not {CALIBRATION_RESULT}")
    return best * 1000.0


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux, else what ``platform`` says)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def host_info() -> dict[str, Any]:
    """The machine a bench runs on: CPU model, logical cores (and those this process may use),
    the Python, and the calibration loop's time."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "calibration_ms": calibration_ms(),
        "calibration": f"swarm.bench.host.calibration_work, {CALIBRATION_ITERATIONS} iterations, "
        f"best of {CALIBRATION_REPEATS}",
    }


def host_line(host: dict[str, Any]) -> str:
    """``host_info()`` in one line."""
    cores = f"{host['cores']} cores"
    if host.get("cores_usable") not in (None, host["cores"]):
        cores += f" ({host['cores_usable']} usable)"
    return (
        f"host: {host['cpu']}, {cores}, {host['python']}; "
        f"calibration loop {host['calibration_ms']:.1f} ms ({host['calibration']})"
    )

