"""``swarm.bench.usage``: a command's whole process tree's CPU time and voluntary context switches,
read from /proc, grandchildren that nobody waits for included."""

from __future__ import annotations

import resource
import subprocess
import sys

import pytest

from swarm.bench.usage import TreeUsage

TREE = """
import os, time
if os.fork() == 0:  # a server, as the fork server: it forks a worker and reaps it itself
    worker = os.fork()
    if worker == 0:
        end = time.process_time() + 0.4
        while time.process_time() < end:
            pass
        for _ in range(50):  # each sleep is a voluntary context switch
            time.sleep(0.002)
        time.sleep(0.3)  # sampled after its sleeps: a thread's last interval is not counted
        os._exit(0)
    os.waitpid(worker, 0)
    time.sleep(2.0)
    os._exit(0)
time.sleep(1.5)  # the command ends without waiting for its server
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads Linux's /proc")
def test_a_worker_that_the_command_never_waits_for_is_counted() -> None:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    command = subprocess.Popen([sys.executable, "-c", TREE])
    usage = TreeUsage(command.pid, interval_s=0.05).start()
    assert command.wait(timeout=30) == 0
    usage.stop()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    figures = usage.figures()
    assert figures is not None
    assert figures.processes == 3  # the command, its server and the server's worker
    assert figures.cpu_s >= 0.3  # the worker's busy loop
    assert figures.voluntary_switches >= 50  # the worker's sleeps
    # What the operating system accounts to the command's waited-for children misses the worker.
    assert (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime) < 0.2


def test_without_proc_there_are_no_figures(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:  # noqa: ANN001
    from swarm.bench import usage

    monkeypatch.setattr(usage, "PROC", tmp_path / "no-proc")
    tree = usage.TreeUsage(1).start()
    tree.stop()
    assert tree.figures() is None
