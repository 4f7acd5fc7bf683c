"""The ``swarm`` console command (``pyproject.toml``), in front of ``swarm.cli.main``.

``swarm run`` forks its processes from a fork server (``swarm.runtime.spawner``) that imports numpy,
CasADi, Zenoh and this project once, in 0.4–0.5 s. Started here, before the CLI's own imports
(typer, rich, pydantic and the mission schema: 0.3 s), the two import side by side on two cores
instead of one after the other. Every other command goes straight on to ``swarm.cli.main``, as
``python -m swarm.cli`` does.
"""

from __future__ import annotations

import sys


def _spawn_method(args: list[str]) -> str | None:
    """The ``--spawn`` value on the command line, if one is given."""
    for index, arg in enumerate(args):
        if arg == "--spawn" and index + 1 < len(args):
            return args[index + 1]
        if arg.startswith("--spawn="):
            return arg.split("=", 1)[1]
    return None


def main() -> None:  # pragma: no cover - console entry point
    args = sys.argv[1:]
    command = next((arg for arg in args if not arg.startswith("-")), None)
    if command == "run" and "--help" not in args:
        from swarm.runtime.spawner import DEFAULT_SPAWN, start_fork_server

        if (_spawn_method(args) or DEFAULT_SPAWN) == "fork-server":
            start_fork_server()
    from swarm.cli import main as cli_main

    cli_main()
