"""How a run's processes yield the CPU and how they end, each checked in a fresh interpreter.

- ``swarm.runtime.priority.yield_cpu``: the nice value, a session of its own where asked, and (where the
  kernel has autogroups) the session's autogroup priority, which is what lowers the process
  against the vehicles' sessions.
- ``swarm.cli.main``: the run's process commands end with ``os._exit`` once done, with their exit
  code and their last words on stderr intact; other commands end as usual.
- ``swarm.runtime.spawner``: a process forked from the fork server is a session of its own, titled by its
  command line, with its output in its log, the environment of its start and its exit code (a
  signal's as ``subprocess`` gives it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from swarm.runtime.plot_workers import PARENT_CHECK_S, PLOT_WORKERS
from tests.support.repo import PAPER, REPO_ROOT

AUTOGROUPS = Path("/proc/sys/kernel/sched_autogroup_enabled")


def _python(*args: str) -> subprocess.CompletedProcess:
    """A fresh interpreter with ``args`` (``-c CODE`` or ``-m MODULE ...``), run to its end."""
    return subprocess.run(
        [sys.executable, *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60, check=False
    )


PROBE = """
import json, os
from swarm.runtime.priority import yield_cpu
before = os.getsid(0)
lowered = yield_cpu({niceness}, own_session={own_session})
autogroup = open("/proc/self/autogroup").read() if os.path.exists("/proc/self/autogroup") else ""
print(json.dumps({{"lowered": lowered, "nice": os.getpriority(os.PRIO_PROCESS, 0),
    "session_before": before, "session": os.getsid(0), "pid": os.getpid(), "autogroup": autogroup}}))
"""


PARENT = """
import json, os, subprocess, sys
def autogroup():
    return open("/proc/self/autogroup").read() if os.path.exists("/proc/self/autogroup") else ""
group = autogroup()
probe = {probe!r}
child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
print(json.dumps({{"child": json.loads(child.stdout), "group": group, "after": autogroup()}}))
"""
"""Runs ``probe`` in a child of its own session (``yield_cpu`` there without ``own_session``)."""


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="no process priorities on this platform")
def test_yield_cpu_lowers_the_session_and_not_only_the_thread() -> None:
    done = _python("-c", PROBE.format(niceness=7, own_session=True))
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["nice"] == 7
    assert seen["session"] == seen["pid"] != seen["session_before"]
    if AUTOGROUPS.exists() and AUTOGROUPS.read_text().strip() == "1":
        assert seen["lowered"] is True
        assert seen["autogroup"].split()[-1] == "7", seen["autogroup"]


RESTORE = """
import json, os
from swarm.runtime.priority import restore_cpu, yield_cpu
lowered = [yield_cpu(8, own_session=True) for _ in range(3)]  # within 100 ms: the kernel's limit
low = open("/proc/self/autogroup").read() if os.path.exists("/proc/self/autogroup") else ""
restored = restore_cpu()
after = open("/proc/self/autogroup").read() if os.path.exists("/proc/self/autogroup") else ""
print(json.dumps({"lowered": lowered, "restored": restored, "low": low, "after": after}))
"""


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="no process priorities on this platform")
def test_restore_cpu_sets_the_session_back_to_the_normal_priority() -> None:
    """The recorder after the stop tick and a plot worker handed the figures are what the run's
    end waits for: their session's autogroup goes back to nice 0 (which any process may do for
    its own), each change taken despite the kernel's one change per 100 ms."""
    done = _python("-c", RESTORE)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    if AUTOGROUPS.exists() and AUTOGROUPS.read_text().strip() == "1":
        assert seen["lowered"] == [True, True, True]
        assert seen["low"].split()[-1] == "8" and seen["restored"] is True
        assert seen["after"].split()[-1] == "0", seen["after"]


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="no process priorities on this platform")
def test_yield_cpu_never_raises_a_priority_already_lower() -> None:
    code = "import os\nos.nice(12)\n" + PROBE.format(niceness=5, own_session=False)
    seen = json.loads(_python("-c", code).stdout)
    assert seen["nice"] == 12


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="no process priorities on this platform")
def test_yield_cpu_leaves_a_shared_session_alone() -> None:
    """Without ``own_session``, a process that does not lead its session keeps the session's
    (the caller's) autogroup priority as it is: it is not its own to change."""
    code = PARENT.format(probe=PROBE.format(niceness=6, own_session=False))
    done = _python("-c", code)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["child"]["nice"] == 6
    assert seen["child"]["lowered"] is False
    assert seen["after"] == seen["group"]


@pytest.mark.parametrize("command", ["agent", "coordinator", "link-emulator", "record"])
def test_a_process_command_ends_with_its_exit_code_and_its_error_message(
    command: str, tmp_path: Path
) -> None:
    missing = tmp_path / "no-such-mission.yaml"
    agent = ["--id", "auv1"] if command == "agent" else []
    done = _python("-m", "swarm.cli", command, "--mission", str(missing), "--run-id", "r1", *agent)
    assert done.returncode == 2
    assert "cannot read mission file" in done.stderr


def test_process_commands_are_the_ones_a_run_starts() -> None:
    from swarm.cli import PROCESS_COMMANDS
    from swarm.mission import load_mission
    from swarm.runtime.launcher import process_commands

    mission = load_mission(PAPER)
    commands = process_commands(PAPER, mission, "r1", "tcp/127.0.0.1:1", False, REPO_ROOT)
    started = {argv[argv.index("swarm.cli") + 1] for argv in commands.values()}
    assert started == PROCESS_COMMANDS


def test_other_commands_end_as_usual() -> None:
    done = _python("-m", "swarm.cli", "validate", str(PAPER))
    assert done.returncode == 0, done.stderr
    assert "valid" in done.stdout + done.stderr


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie, or no process, is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _wait_until(condition: Callable[[], bool], timeout_s: float = 30.0) -> bool:
    """Whether ``condition`` came true within ``timeout_s``, looked at every 50 ms."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _parent_pid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2 :].split()[1])


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
@pytest.mark.parametrize("from_fork_server", [False, True], ids=["spawned", "forked"])
def test_plot_workers_stop_themselves_when_their_launcher_is_killed(from_fork_server: bool) -> None:
    """The workers run in a session of their own, out of reach of the launcher's terminal: a
    launcher killed outright must not leave them behind, whether they are its own children
    (fresh interpreters) or the fork server's (``swarm run``), nor the fork server."""
    script = (
        "import time\nfrom swarm.runtime.plot_workers import PlotWorkers\n"
        + (
            "import multiprocessing.forkserver\nfrom swarm.runtime.spawner import start_fork_server\n"
            "start_fork_server()\nmultiprocessing.forkserver.ensure_running()\n"
            "server = [multiprocessing.forkserver._forkserver._forkserver_pid]\n"
            if from_fork_server
            else "server = []\n"
        )
        + "workers = PlotWorkers()\nprint(*workers.pids, flush=True)\nprint(*server, flush=True)\n"
        + "time.sleep(120)"
    )
    launcher = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        pids = [int(pid) for pid in launcher.stdout.readline().split()]
        server = [int(pid) for pid in launcher.stdout.readline().split()]
        assert len(pids) == PLOT_WORKERS and all(_running(pid) for pid in pids)
        assert len(server) == int(from_fork_server)
        assert {_parent_pid(pid) for pid in pids} == ({server[0]} if from_fork_server else {launcher.pid})
        time.sleep(2 * PARENT_CHECK_S)  # idle, with their launcher there: they stay
        assert all(_running(pid) for pid in pids)
    finally:
        launcher.kill()
        launcher.wait()
    pids += server
    _wait_until(lambda: not any(_running(pid) for pid in pids))
    left = [pid for pid in pids if _running(pid)]
    for pid in left:  # stop what the test started, by pid, before failing
        os.kill(pid, 9)
    assert not left


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
def test_a_forked_process_is_a_session_of_its_own_titled_by_its_command(
    tmp_path: Path, loopback_router: str
) -> None:
    """The link emulator, forked, against a router of the test's own: it waits there for vehicles
    that never come, until the test kills it by pid."""
    from swarm.runtime.spawner import COMMAND_PREFIX, spawn

    log = tmp_path / "emulator.log"
    argv = [
        *COMMAND_PREFIX,
        "link-emulator",
        "--mission",
        str(PAPER),
        "--run-id",
        "forked",
        "--connect",
        loopback_router,
    ]
    child = spawn(argv, log, "fork-server")
    try:
        assert child.poll() is None
        assert _wait_until(lambda: " ".join(argv) in Path(f"/proc/{child.pid}/cmdline").read_text())
        assert os.getsid(child.pid) == child.pid != os.getsid(0)
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.5)
    finally:
        child.kill()
        code = child.wait(timeout=30)
    assert code == child.returncode == -9
    assert not _running(child.pid)


@pytest.mark.parametrize("method", ["fork-server", "exec"])
def test_a_spawned_command_writes_its_log_and_takes_the_environment_of_its_start(
    method: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rich sizes the help to ``COLUMNS``, read in the child when it runs: set after the fork
    server has started, it must still reach the forked process. A missing mission file: exit 2,
    the error in the log."""
    from swarm.runtime.spawner import COMMAND_PREFIX, spawn, start_fork_server

    start_fork_server()
    widths = {}
    for columns in ("60", "120"):
        monkeypatch.setenv("COLUMNS", columns)
        log = tmp_path / f"help-{columns}.log"
        assert spawn([*COMMAND_PREFIX, "record", "--help"], log, method).wait(timeout=60) == 0
        lines = log.read_text().splitlines()
        assert any("--mission" in line for line in lines)
        widths[columns] = max(len(line) for line in lines)
    assert widths["60"] <= 60 < widths["120"] <= 120
    log = tmp_path / "missing.log"
    missing = [*COMMAND_PREFIX, "coordinator", "--mission", str(tmp_path / "none.yaml")]
    assert spawn(missing, log, method).wait(timeout=60) == 2
    assert "cannot read mission file" in log.read_text()


def test_only_swarm_command_lines_are_forked(tmp_path: Path) -> None:
    from swarm.runtime.spawner import spawn

    with pytest.raises(ValueError, match="not a swarm command line"):
        spawn([sys.executable, "-c", "print(1)"], tmp_path / "x.log", "fork-server")
    with pytest.raises(ValueError, match="fork-server, exec"):
        spawn([sys.executable, "-m", "swarm.cli", "validate"], tmp_path / "x.log", "vfork")  # type: ignore[arg-type]


def test_the_console_entry_starts_light_and_reads_the_spawn_method() -> None:
    """``swarm.entry`` starts the fork server before the CLI's imports: it must not make them."""
    code = (
        "import sys\nimport swarm.entry, swarm.runtime.spawner\n"
        "heavy = ('typer', 'rich', 'pydantic', 'numpy', 'casadi', 'zenoh')\n"
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    done = _python("-c", code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
    from swarm.entry import _spawn_method

    assert _spawn_method(["run", "m.yaml", "--spawn", "exec"]) == "exec"
    assert _spawn_method(["run", "--spawn=exec", "m.yaml"]) == "exec"
    assert _spawn_method(["run", "m.yaml"]) is None


def test_only_the_fork_servers_first_start_sets_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Once the server runs, starting it again or spawning must not touch ``os.environ``: the
    launcher's Zenoh and progress threads are running by then."""
    from swarm.runtime import spawner

    spawner.start_fork_server()

    def environment_touched(values: object) -> None:
        raise AssertionError("os.environ set again after the fork server had started")

    monkeypatch.setattr(spawner, "_environment", environment_touched)
    spawner.start_fork_server()
    log = tmp_path / "help.log"
    assert spawner.spawn([*spawner.COMMAND_PREFIX, "record", "--help"], log).wait(timeout=60) == 0
    assert "--mission" in log.read_text()
