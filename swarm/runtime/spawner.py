"""How the launcher starts the processes of a run: forked from a pre-imported fork server, or as fresh
interpreters.

A process of a run spends 0.3–0.5 s of CPU importing numpy, CasADi, pydantic, Zenoh and this project
before it does anything, and a run starts six of them at once. ``fork-server`` (the default) imports
all of that once, in a server process started before the launcher opens its Zenoh session, and forks
each process from it: every one is still its own OS process with its own pid, session, log and exit
code, and runs the same command as ``python -m swarm.cli ...`` would (``swarm.cli.main``), but
starts with the imports done. The server itself never opens a Zenoh session, and no thread runs in
it when it forks (BLAS is single-threaded there), so nothing is forked mid-flight. ``exec`` starts
fresh interpreters instead (``subprocess.Popen``), one per command line, as docker-compose does.

Each forked process gets the launcher's environment as of its start. Variables that take effect when
a library is imported (``OPENBLAS_NUM_THREADS``, ``PYTHONPATH``) are the ones the fork server
started with: the launcher's first run in its interpreter.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing
import multiprocessing.forkserver
import os
import shlex
import signal
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Literal, Protocol

import setproctitle

SpawnMethod = Literal["fork-server", "exec"]
SPAWN_METHODS: tuple[SpawnMethod, ...] = ("fork-server", "exec")
DEFAULT_SPAWN: SpawnMethod = "fork-server"

COMMAND_MODULE = "swarm.cli"
"""The module whose ``main()`` runs a process command line: the CLI, named here and imported only in
a forked child, so that the spawner does not depend on the layer above it."""
COMMAND_PREFIX = (sys.executable, "-m", COMMAND_MODULE)
"""How a process command line starts (``exec``); a forked process runs what follows it."""

PRELOADED_MODULES = (
    "swarm.cli",
    "agents.process",
    "link_emulator.process",
    "swarm.runtime.coordinator",
    "swarm.runtime.recorder",
)
"""What the fork server imports once, for every process of a run (numpy, CasADi, Zenoh, pydantic,
msgpack and mcap come with them)."""

CHILD_ENVIRONMENT = {"PYTHONUNBUFFERED": "1"}
SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
"""Given to every child unless the user's environment sets them: a run is already one process
per role, and BLAS threads in each of them only contend for the same cores."""


LAUNCHER_ONLY = ("SWARM_SET",)
"""Not handed on to the children: ``SWARM_SET`` (``swarm.cli.SET_ENVIRONMENT_VARIABLE``, the
``--set`` overrides) was applied by the launcher already, and every child loads the run's own
mission.yaml with them in; read again by a child, it would win over an explicit ``--set`` of
``swarm run``.
Named here rather than imported: this module is imported before the fork server starts, ahead of
the CLI and the mission schema, and must stay light."""


def child_environment() -> dict[str, str]:
    """The environment every process of a run gets: the launcher's, with the defaults above, less
    ``LAUNCHER_ONLY``."""
    environment = {**SINGLE_THREADED_BLAS, **os.environ, **CHILD_ENVIRONMENT}
    for name in LAUNCHER_ONLY:
        environment.pop(name, None)
    return environment


class Child(Protocol):
    """The launcher's handle on one process of a run (the part of ``subprocess.Popen`` it uses)."""

    pid: int

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, signum: int) -> None: ...

    def kill(self) -> None: ...


class ForkedChild:
    """A process forked by the fork server. Its exit code is the server's ``waitpid`` status,
    relayed: negative for a signal, as ``subprocess.Popen`` gives it."""

    def __init__(self, process: multiprocessing.process.BaseProcess, argv: list[str]) -> None:
        self._process = process
        self.args = argv
        self.pid: int = process.pid

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        code = self._process.exitcode
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


@contextlib.contextmanager
def _environment(values: Mapping[str, str]) -> Iterator[None]:
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(values)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


@contextlib.contextmanager
def _main_module_left_out() -> Iterator[None]:
    """While a process is handed to the fork server: multiprocessing would have the child import
    the launcher's ``__main__`` first (a user's script, run again without its main guard); a
    forked command needs nothing from it."""
    main = sys.modules["__main__"]
    saved = {name: main.__dict__[name] for name in ("__spec__", "__file__") if name in main.__dict__}
    main.__spec__ = None
    main.__dict__.pop("__file__", None)
    try:
        yield
    finally:
        main.__dict__.update(saved)


_fork_server_started = False
"""Whether ``start_fork_server`` has started this interpreter's fork server."""


def start_fork_server() -> None:
    """Start the fork server if this interpreter has none yet. It returns at once: the server
    imports ``PRELOADED_MODULES`` meanwhile, and the first ``spawn`` waits for it.

    The server takes the process's environment as it starts, so the children's defaults are put
    into ``os.environ`` for that moment: call this before the launcher has threads that may read
    the environment (the ``swarm`` entry point and ``swarm run`` do). Later calls leave the
    environment alone and do nothing; a server that has died is started again by
    multiprocessing at the next ``spawn``, in the environment as it is then."""
    global _fork_server_started
    if _fork_server_started:
        return
    multiprocessing.set_forkserver_preload(list(PRELOADED_MODULES))
    with _environment(child_environment()):
        multiprocessing.forkserver.ensure_running()
    _fork_server_started = True


def fork_server_running() -> bool:
    """Whether this interpreter has started its fork server (``start_fork_server``)."""
    return _fork_server_started


def helper_context() -> multiprocessing.context.BaseContext:
    """Where the launcher's helper processes (the plot workers) come from: the fork server when
    it runs (they then start with numpy and this project imported: 0.4 s of CPU less each, on
    the paper mission), else fresh interpreters (``spawn``; never ``fork``: the caller may hold
    a Zenoh session). Start them with ``start_helper``."""
    return multiprocessing.get_context("forkserver" if fork_server_running() else "spawn")


def start_helper(process: multiprocessing.process.BaseProcess) -> None:
    """Start a process of ``helper_context`` without the caller's ``__main__``."""
    with _main_module_left_out():
        process.start()


def _run_forked(argv: list[str], log_path: str, environment: dict[str, str]) -> None:
    """In the forked process: what the command line ``argv`` does, in a session of its own, with
    stdout and stderr to the log, and ``argv`` as its title in ``ps`` (else it would read as the
    fork server's)."""
    setproctitle.setproctitle(shlex.join(argv))
    os.setsid()  # as ``start_new_session``: the terminal's ^C is for the launcher alone
    os.environ.clear()
    os.environ.update(environment)
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    sys.argv = ["swarm", *argv[len(COMMAND_PREFIX) :]]
    importlib.import_module(COMMAND_MODULE).main()


def spawn(argv: list[str], log_path: Path, method: SpawnMethod = DEFAULT_SPAWN) -> Child:
    """Start the command line ``argv`` (``COMMAND_PREFIX`` + a command) with stdout and stderr
    to ``log_path``, in a session of its own."""
    if method not in SPAWN_METHODS:
        raise ValueError(f"unknown spawn method {method!r}; choose from {', '.join(SPAWN_METHODS)}")
    if method == "exec":
        log = open(log_path, "wb")  # noqa: SIM115 - handed to the child, closed when it ends
        return subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, env=child_environment(), start_new_session=True
        )
    if tuple(argv[: len(COMMAND_PREFIX)]) != COMMAND_PREFIX:
        raise ValueError(f"not a swarm command line: {argv}")
    start_fork_server()
    context = multiprocessing.get_context("forkserver")
    process = context.Process(
        target=_run_forked,
        args=(argv, str(log_path), child_environment()),
        name=argv[len(COMMAND_PREFIX)],
    )
    with _main_module_left_out():
        process.start()
    return ForkedChild(process, argv)
