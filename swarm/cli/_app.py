"""The CLI's shared parts: the typer app, the console, mission loading with ``--set``, the options
several commands take, progress and result printing."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from swarm.mission import Mission, MissionError, load_mission

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Distributed NMPC (CLF + CBF) for chains of BlueROV2 AUVs: simulate, run, report.",
)
console = Console(stderr=True)


def _error(message: str, highlight: bool = True) -> None:
    """An ``error:`` line on stderr; the message is printed as it is (a bracketed word in a path or
    a message, "[ms]", is not taken for rich markup)."""
    console.print(f"[bold red]error:[/] {escape(message)}", highlight=highlight)


PROGRESS_REFRESH_HZ = 2.0
"""How often the progress bar redraws (rich's default is 10 Hz): enough to read, and the launcher
shares the machine's cores with the vehicles."""

SET_ENVIRONMENT_VARIABLE = "SWARM_SET"
"""Overrides for a process given no ``--set``: KEY=VALUE words separated by spaces (how a compose
file hands the same overrides to every container: docker-compose.yml passes it through)."""
SetOption = typer.Option(
    None,
    "--set",
    envvar=SET_ENVIRONMENT_VARIABLE,
    help="Override a mission setting, KEY=VALUE (YAML value); repeatable. E.g. link.preset=modem. "
    f"Without --set: ${SET_ENVIRONMENT_VARIABLE}, space-separated.",
)


LiveOption = typer.Option(
    False,
    "--live",
    help="Serve the run to Foxglove on a WebSocket as it goes: the recording's "
    "channels, through the Foxglove SDK (docs/recording.md).",
)
LiveHostOption = typer.Option("127.0.0.1", "--live-host", help="Address the live server listens on.")
LivePortOption = typer.Option(8765, "--live-port", help="Port of the live server (0: any free port).")
LiveWaitOption = typer.Option(
    0.0,
    "--live-wait-client",
    help="Hold the start until a client has subscribed to a channel, up to this many seconds "
    "(0: do not wait).",
)


def _live_settings(live: bool, host: str, port: int, wait_client_s: float):
    """The live server's settings, its port checked free now (a busy one: exit 2, naming it)."""
    if not live:
        return None
    from swarm.runtime.live import LivePortBusy, LiveSettings, check_port_free

    try:
        check_port_free(host, port)
    except LivePortBusy as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    return LiveSettings(host, port, wait_client_s)


def _load(
    mission_path: Path,
    overrides: list[str] | None = None,
    faults: list[str] | None = None,
    runs: bool = False,
) -> Mission:
    """``runs``: the mission is about to run here, so its solver must be one this machine has."""
    try:
        mission = load_mission(mission_path, overrides, faults)
    except MissionError as exc:
        _error(str(exc), highlight=False)
        raise typer.Exit(code=2) from None
    if runs and mission.controller.solver == "acados":
        from agents.control.acados_rti import acados_installed

        if not acados_installed():
            _error(
                f"{mission_path}: controller.solver: acados, but acados is not installed here "
                "(python -m agents.compiled.blasfeo install); choose baseline or rti"
            )
            raise typer.Exit(code=2)
    return mission


def _output_directory(out: Path) -> Path:
    """``out``, created if need be, for a command's results; exit 2 with the reason where it cannot
    be (a file of that name, no permission), before any work is done."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        _error(f"--out {out}: a file of that name is in the way; give a directory")
        raise typer.Exit(code=2) from None
    except OSError as exc:
        _error(f"--out {out}: cannot create the directory: {exc.strerror or exc}")
        raise typer.Exit(code=2) from None
    return out


def _write(path: Path | None, text: str) -> None:
    """``text`` into the file ``path`` (said on stderr), or on stdout for None."""
    if path is None:
        sys.stdout.write(text)
        return
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        _error(f"{path}: cannot write: {exc.strerror or exc}")
        raise typer.Exit(code=2) from None
    console.print(f"wrote {path}", highlight=False)


@contextlib.contextmanager
def mission_progress(label: str, total_steps: int, dt: float) -> Iterator[Callable[[int, int, float], None]]:
    """A progress bar in mission time and real-time factor; yields the callback drivers call."""
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("t = {task.fields[sim_t]:.1f} / {task.fields[duration]:.1f} s"),
        TextColumn("real-time factor {task.fields[rtf]:.2f}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        refresh_per_second=PROGRESS_REFRESH_HZ,
    ) as bar:
        task = bar.add_task(label, total=total_steps, sim_t=0.0, duration=total_steps * dt, rtf=0.0)

        def progress(done: int, _total: int, wall_s: float) -> None:
            bar.update(task, completed=done, sim_t=done * dt, rtf=(done * dt) / max(wall_s, 1e-9))

        yield progress


def _print_results(out: Path, summary: dict, plots: list[Path] | Exception | None) -> None:
    """The figures drawn (``plots``: their paths, or the exception that stopped them, raised here),
    the summary table, and where the results are."""
    from swarm.results import print_summary_table

    if isinstance(plots, Exception):
        raise plots
    for path in plots or ():
        console.print(f"plot: {path}")
    print_summary_table(summary)
    drawn = ", *.png" if plots else ""
    console.print(f"results in {out}/ (timeseries/*.csv, summary.json{drawn})")


DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MissionOption = typer.Option(..., "--mission", "-m", help="Mission file (YAML).")
RunIdOption = typer.Option("local", "--run-id", help="Run id: the key-expression prefix swarm/<run-id>/.")
ConnectOption = typer.Option(
    DEFAULT_ENDPOINT, "--connect", help="Zenoh router endpoint to connect to (client mode)."
)
RealtimeOption = typer.Option(False, "--realtime", help="Wall-clock control loops instead of lockstep.")


def _process_context(
    mission_file: Path, run_id: str, connect: str, principal: str, overrides: list[str] | None
) -> tuple[Mission, object, object]:
    """The mission (with its ``--set`` overrides), the run's keys, and this process's way onto the
    bus: as ``principal`` (its own user, with the mission's ``security:`` on). Every process of a
    run must be given the same overrides."""
    from swarm.mission.security import SecurityError
    from swarm.runtime.security import secured_client_config
    from swarm.wire.keys import Keys

    mission = _load(mission_file, overrides, runs=True)
    try:
        keys = Keys(run_id)
        bus = secured_client_config(connect, mission.security, principal)
    except (ValueError, SecurityError) as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    return mission, keys, bus
