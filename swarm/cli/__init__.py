"""The ``swarm`` command line (typer): one subcommand per thing a user runs; arguments, checks and
printing only, the work behind them in the layers below (``swarm.runtime.commands`` and others).

The commands are in ``missions``, ``processes``, ``results`` and ``campaign``; ``_app`` holds what they share.
"""

from __future__ import annotations

import os
import sys

from swarm.cli import campaign, missions, processes, results  # noqa: F401  (they register their commands)
from swarm.cli._app import SET_ENVIRONMENT_VARIABLE, SetOption, app

__all__ = ["PROCESS_COMMANDS", "SET_ENVIRONMENT_VARIABLE", "SetOption", "app", "main"]

PROCESS_COMMANDS = frozenset({"agent", "link-emulator", "coordinator", "record"})
"""The commands of the processes ``swarm run`` starts. Run as a process of their own (``swarm
...``, ``python -m swarm.cli ...``), they end with ``os._exit`` once done: each has closed its
Zenoh session and every file it writes by then, so the interpreter's own teardown of casadi,
numpy and Zenoh would only add a tenth of a second or more to each process's end, which at the
end of a run five processes spend at once while the launcher waits for their exit codes and the
plots are drawn. ``run`` itself ends as usual: its multiprocessing queues (the plot workers')
are released by the interpreter's exit handlers."""


def main() -> None:  # pragma: no cover - console entry point
    """The ``swarm`` command: ``app`` as a process."""
    command = next((arg for arg in sys.argv[1:] if not arg.startswith("-")), None)
    try:
        app()
    except SystemExit as done:
        if command not in PROCESS_COMMANDS:
            raise
        code = done.code
        if code is None:
            code = 0
        elif not isinstance(code, int):
            print(code, file=sys.stderr)
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


