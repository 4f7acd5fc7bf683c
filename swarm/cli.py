"""The ``swarm`` command line (typer): one subcommand per thing a user runs."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from swarm.mission import Mission, MissionError, load_mission
from swarm.runtime.spawner import DEFAULT_SPAWN
from swarm.wire.keys import COORDINATOR_ID, EMULATOR_ID, RECORDER_ID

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
    console.print(f"results in {out}/ (timeseries/*.csv, summary.json, *.png)")


@app.command()
def simulate(
    mission_file: Path = typer.Argument(..., help="Mission file (YAML)."),
    out: Path = typer.Option(Path("runs/simulate"), "--out", "-o", help="Output directory."),
    steps: int | None = typer.Option(
        None, help="Stop after this many control steps (default: the whole mission)."
    ),
    plots: bool = typer.Option(True, help="Draw the PNG plots at the end."),
    overrides: list[str] | None = SetOption,
    live: bool = LiveOption,
    live_host: str = LiveHostOption,
    live_port: int = LivePortOption,
    live_wait_client: float = LiveWaitOption,
) -> None:
    """Run a mission in one process (every agent, its plant, the channel model) and write results."""
    from swarm.runtime.commands import finish_results
    from swarm.sim.simulate import simulate as run_simulation

    mission = _load(mission_file, overrides, runs=True)
    if mission.process_faults():
        labels = [f.label() for f in mission.process_faults()]
        _error(f"{mission_file}: faults {labels} act on processes; use swarm run")
        raise typer.Exit(code=2)
    settings = _live_settings(live, live_host, live_port, live_wait_client)
    total = mission.n_steps if steps is None else min(steps, mission.n_steps)
    dt = mission.timing.control_dt_s
    with contextlib.ExitStack() as stack:
        on_step = None
        if settings is not None:
            from swarm.runtime.live import LivePortBusy, LiveSimulation

            try:
                watched = stack.enter_context(LiveSimulation(mission, settings))
            except LivePortBusy as exc:
                _error(str(exc))
                raise typer.Exit(code=2) from None
            console.print(f"live: ws://{settings.host}:{watched.port} (open a Foxglove WebSocket connection)")
            on_step = watched.step
        with mission_progress(mission.name, total, dt) as progress:
            result = run_simulation(
                mission, out, mission_path=mission_file, progress=progress, steps=steps, on_step=on_step
            )
    console.print(f"simulated {result.steps * dt:.1f} s in {result.wall_s:.1f} s of wall time")
    finished = finish_results(out, {"wall_s": result.wall_s, "links": result.links}, plots=plots)
    _print_results(out, finished.summary, finished.plots)


@app.command("compile")
def compile_solvers(
    mission_files: list[Path] = typer.Argument(..., help="Mission files whose fast-path solvers to build."),
) -> None:
    """Compile the fast solver path's stage functions for these missions into the cache
    ($SWARM_CACHE_DIR, else ~/.cache/dnmpc-swarm), so that no run waits for the C compiler,
    and the plant's, the estimator's and the safety filter's functions; and, for a mission with
    ``solver: acados``, acados' generated solver too."""
    from agents.compiled.codegen import cache_dir
    from swarm.runtime.commands import CompileFailed, compile_mission

    for path in mission_files:
        mission = _load(path, runs=True)
        try:
            for done in compile_mission(mission):
                if done.built is None:
                    what = f"{', '.join(done.names)} in"
                else:
                    what = f"{done.names[0]} {'compiled' if done.built else 'already in'}"
                console.print(f"{path}: {what} {cache_dir()}", highlight=False)
        except CompileFailed as exc:
            _error(f"{path}: {exc}")
            raise typer.Exit(code=1) from None


@app.command()
def credentials(
    mission_file: Path = typer.Argument(..., help="Mission file (YAML): its team names the agents."),
    out: Path = typer.Option(..., "--out", "-o", help="Credentials file to write (user:password lines)."),
    overwrite: bool = typer.Option(False, help="Replace an existing file."),
    overrides: list[str] | None = SetOption,
) -> None:
    """Write a credentials file with a fresh random password for every process of the mission
    (coordinator, emulator, recorder, launcher, each agent), for its ``security:`` section."""
    from swarm.mission.security import SecurityError
    from swarm.runtime.security import create_credentials, principals

    mission = _load(mission_file, overrides)
    try:
        create_credentials(out, principals(mission.chain_order()), overwrite=overwrite)
    except (SecurityError, OSError) as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    console.print(f"wrote {out} (mode 0600): {', '.join(principals(mission.chain_order()))}")


@app.command()
def bench(
    mission_file: Path = typer.Option(
        Path("mission_files/paper.yaml"), "--mission", help="Mission the solver comparison is cut from."
    ),
    duration: float = typer.Option(
        45.0, help="Seconds of the mission (leader + first follower) per solver path."
    ),
    solver: list[str] | None = typer.Option(
        None, "--solver", help="Solver paths to compare (default: baseline rti, and acados where installed)."
    ),
    scale: str = typer.Option(
        "3,5,10,20", help="Chain sizes of the scale run, comma-separated; '' for none."
    ),
    scale_duration: float = typer.Option(10.0, help="Mission length of each scale run [s]."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Keep the runs here (default: a temporary directory)."
    ),
    paper_runs: int = typer.Option(
        1,
        "--paper-runs",
        min=0,
        help="Whole `swarm run` runs of the mission on the fast path, timed (0: none).",
    ),
    cold_paper_run: bool = typer.Option(
        False, "--cold-paper-run", help="One more whole run on an empty solver cache (compilation included)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object on stdout."),
    markdown: Path | None = typer.Option(
        None, "--markdown", help="Also write the figures as the benchmarks page (docs/benchmarks.md)."
    ),
) -> None:
    """Measure the solver paths side by side on one closed loop, whole runs of the mission, and
    the runtime at scale."""
    import json

    from swarm.bench import bench as run_bench
    from swarm.bench import bench_markdown, default_solvers, print_bench
    from swarm.mission import ControllerSpec

    allowed = ControllerSpec.model_fields["solver"].annotation.__args__
    solvers = solver or list(default_solvers())
    unknown = [s for s in solvers if s not in allowed]
    if unknown:
        _error(f"unknown solver(s) {unknown}; choose from {list(allowed)}")
        raise typer.Exit(code=2)
    try:
        sizes = [int(n) for n in scale.split(",") if n.strip()]
    except ValueError:
        _error(f"--scale {scale!r}: expected comma-separated integers")
        raise typer.Exit(code=2) from None
    _load(mission_file, None)  # a clear error for a bad mission file, before any work

    def progress(label: str, step: int, total: int) -> None:
        if step == 0 or step == total or step % 100 == 0:
            console.print(f"bench: {label} {step}/{total}", highlight=False)

    result = run_bench(
        mission_file, duration, solvers, sizes, scale_duration, out, progress, paper_runs, cold_paper_run
    )
    print_bench(result, console)
    if markdown is not None:
        _write(markdown, bench_markdown(json.loads(json.dumps(result, default=str))))
    if as_json:
        print(json.dumps(result, indent=2, default=str))


@app.command("bench-report")
def bench_report(
    bench_json: Path = typer.Argument(..., help="What `swarm bench --json` printed, as a file."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Page to write (default: stdout)."),
) -> None:
    """Write the benchmarks page (docs/benchmarks.md) from a bench's JSON: the host and the tables."""
    import json

    from swarm.bench import bench_markdown

    try:
        page = bench_markdown(json.loads(bench_json.read_text(encoding="utf-8")))
    except OSError as exc:
        _error(f"{bench_json}: cannot read: {exc.strerror or exc}")
        raise typer.Exit(code=2) from None
    except (ValueError, KeyError, TypeError) as exc:
        _error(f"{bench_json}: not the JSON of swarm bench --json ({type(exc).__name__}: {exc})")
        raise typer.Exit(code=2) from None
    _write(out, page)


@app.command()
def schema(
    out: Path | None = typer.Option(None, "--out", "-o", help="Write the JSON Schema here."),
    markdown: Path | None = typer.Option(
        None, "--markdown", help="Write the mission reference page (docs/missions.md) here."
    ),
) -> None:
    """The JSON Schema of a mission file, from the mission models; on stdout unless --out or
    --markdown says where (the schema shipped in mission_files/ is what --out writes)."""
    from swarm.mission.reference import reference_markdown, schema_text

    if out is not None or markdown is None:
        _write(out, schema_text())
    if markdown is not None:
        _write(markdown, reference_markdown())


@app.command()
def report(run_dir: Path = typer.Argument(..., help="A run directory written by simulate or run.")) -> None:
    """Redraw a run's plots and print its summary as a table."""
    if not (run_dir / "timeseries").is_dir():
        _error(f"{run_dir}: no timeseries/ directory (not a run directory)")
        raise typer.Exit(code=2)
    from swarm.runtime.commands import report_run

    finished = report_run(run_dir)
    _print_results(run_dir, finished.summary, finished.plots)


@app.command()
def validate(
    mission_file: Path = typer.Argument(..., help="Mission file (YAML)."),
    overrides: list[str] | None = SetOption,
) -> None:
    """Check a mission file (with its ``--set`` overrides) and print what it holds."""
    mission = _load(mission_file, overrides)
    chain = " → ".join(mission.chain_order())
    console.print(
        f"{mission_file}: valid (schema v{mission.version}); chain {chain}; {mission.duration_s} s; "
        f"{len(mission.obstacles)} obstacle(s); d_c = {mission.communication_range_m} m; "
        f"solver {mission.controller.solver}"
    )
    if mission.faults:
        console.print(f"faults: {', '.join(fault.label() for fault in mission.faults)}", highlight=False)
    if mission.security.enabled:
        console.print(f"security: on, credentials {mission.security.credentials_file}", highlight=False)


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


@app.command()
def agent(
    mission_file: Path = MissionOption,
    agent_id: str = typer.Option(..., "--id", help="Which AUV of the mission this process is."),
    run_id: str = RunIdOption,
    connect: str = ConnectOption,
    realtime: bool = RealtimeOption,
    overrides: list[str] | None = SetOption,
) -> None:
    """One AUV: its plant and its NMPC, on the Zenoh network."""
    from agents.process import run_agent

    mission, keys, bus = _process_context(mission_file, run_id, connect, agent_id, overrides)
    raise typer.Exit(code=run_agent(mission, agent_id, keys, bus, realtime))


@app.command("link-emulator")
def link_emulator(
    mission_file: Path = MissionOption,
    run_id: str = RunIdOption,
    connect: str = ConnectOption,
    realtime: bool = RealtimeOption,
    overrides: list[str] | None = SetOption,
) -> None:
    """The acoustic channel between agents: range, delay, air time, loss."""
    from link_emulator.process import run_link_emulator

    mission, keys, bus = _process_context(mission_file, run_id, connect, EMULATOR_ID, overrides)
    raise typer.Exit(code=run_link_emulator(mission, keys, bus, realtime))


@app.command()
def coordinator(
    mission_file: Path = MissionOption,
    run_id: str = RunIdOption,
    connect: str = ConnectOption,
    realtime: bool = RealtimeOption,
    overrides: list[str] | None = SetOption,
    with_recorder: bool = typer.Option(
        False,
        "--with-recorder",
        help="Also wait for the recorder's liveliness token before starting the clock.",
    ),
) -> None:
    """The base computer: mission clock, and AUV1's reference and formation schedule."""
    from swarm.runtime.coordinator import run_coordinator

    mission, keys, bus = _process_context(mission_file, run_id, connect, COORDINATOR_ID, overrides)
    wait_for = ()
    if with_recorder:
        wait_for = (keys.alive("recorder", RECORDER_ID),)
    raise typer.Exit(code=run_coordinator(mission, keys, bus, realtime, wait_for=wait_for))


@app.command()
def record(
    mission_file: Path = MissionOption,
    run_id: str = RunIdOption,
    connect: str = ConnectOption,
    out: Path = typer.Option(Path("runs/record"), "--out", "-o", help="Directory for run.mcap."),
    realtime: bool = RealtimeOption,
    overrides: list[str] | None = SetOption,
    await_summary: float = typer.Option(
        0.0,
        "--await-summary",
        help="After the stop tick, wait up to this many seconds for the launcher's summary.json "
        "(what `swarm run` does); 0: end once every process's stats are in.",
    ),
    live: bool = LiveOption,
    live_host: str = LiveHostOption,
    live_port: int = LivePortOption,
    live_wait_client: float = LiveWaitOption,
) -> None:
    """Record a run's whole key space to DIR/run.mcap (raw messages + Foxglove scene and plots)."""
    from swarm.runtime.recorder import run_recorder

    mission, keys, bus = _process_context(mission_file, run_id, connect, RECORDER_ID, overrides)
    if overrides:  # the recording keeps the mission that was flown, overrides applied
        from swarm.mission import dump_mission

        out.mkdir(parents=True, exist_ok=True)
        mission_file = out / "mission.yaml"
        dump_mission(mission, mission_file)
    settings = None
    if live:
        from swarm.runtime.live import LiveSettings

        settings = LiveSettings(live_host, live_port, live_wait_client)
    code = run_recorder(mission, mission_file, keys, bus, out, realtime, await_summary, live=settings)
    raise typer.Exit(code=code)


@app.command()
def replay(
    recording: Path = typer.Argument(..., help="A run.mcap written by the recorder."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Output directory (default: replay/ beside the recording)."
    ),
    plots: bool = typer.Option(True, help="Draw the PNG plots at the end."),
) -> None:
    """Rebuild a run's time series and summary.json from its recording alone."""
    from swarm.results.replay import replay_recording, summary_differences
    from swarm.runtime.commands import finish_results

    if not recording.is_file():
        _error(f"{recording}: no such file")
        raise typer.Exit(code=2)
    out = out if out is not None else recording.parent / "replay"
    try:
        outcome = replay_recording(recording, out)
    except ValueError as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    if outcome.truncated:
        console.print(
            f"[yellow]recording truncated[/] ({outcome.truncated}): replayed up to its last complete chunk"
        )
    console.print(f"replayed {outcome.steps} steps from {recording}")
    finished = finish_results(out, outcome.extra, plots=plots)
    _print_results(out, finished.summary, finished.plots)
    if outcome.recorded_summary is not None:
        differences = summary_differences(finished.summary, outcome.recorded_summary)
        if differences:
            console.print("[bold red]the replayed summary differs from the recorded one:[/]")
            for line in differences[:20]:
                console.print(f"  {line}", highlight=False)
            raise typer.Exit(code=1)
        console.print("replayed summary equals the recorded one (mission, team, agents)")


@app.command()
def serve(
    run_dir: Path = typer.Argument(..., help="A run directory holding run.mcap (or the run.mcap itself)."),
    speed: float = typer.Option(1.0, "--speed", help="Times real time (2: twice as fast)."),
    live_host: str = LiveHostOption,
    live_port: int = LivePortOption,
    wait_client: float = typer.Option(
        60.0, "--wait-client", help="Start playing once a client subscribes, or after this many seconds."
    ),
    hold: float = typer.Option(1.0, "--hold", help="Keep serving this many seconds after the last message."),
) -> None:
    """Play a finished recording to Foxglove's WebSocket, as `swarm run --live` serves a run."""
    from swarm.runtime.live import LivePortBusy, serve_recording

    path = run_dir / "run.mcap" if run_dir.is_dir() else run_dir
    if not path.is_file():
        _error(f"{path}: no such file")
        raise typer.Exit(code=2)
    if speed <= 0:
        _error(f"--speed {speed:g}: must be > 0")
        raise typer.Exit(code=2)
    settings = _live_settings(True, live_host, live_port, 0.0)

    def ready(port: int) -> None:
        console.print(
            f"serving {path} on ws://{settings.host}:{port} (at {speed:g}x, once a client subscribes)"
        )

    try:
        played = serve_recording(path, live_host, live_port, speed, wait_client, hold, on_ready=ready)
    except LivePortBusy as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    except ValueError as exc:
        _error(str(exc))
        raise typer.Exit(code=2) from None
    except KeyboardInterrupt:
        raise typer.Exit(code=130) from None
    console.print(
        f"played {played.messages} messages on {played.channels} channels in {played.duration_s:.1f} s"
    )


@app.command()
def router(
    listen: list[str] = typer.Option(
        ["tcp/127.0.0.1:7447"], "--listen", help="Endpoint(s) to listen on; repeatable. Loopback unless told."
    ),
) -> None:
    """A Zenoh router for a run whose processes live in several containers or on several machines."""
    from swarm.runtime.commands import serve_router

    serve_router(
        listen,
        lambda: console.print(f"zenoh router listening on {', '.join(listen)} (multicast scouting off)"),
    )


@app.command()
def run(
    mission_file: Path = typer.Argument(..., help="Mission file (YAML)."),
    out: Path = typer.Option(Path("runs/run"), "--out", "-o", help="Output directory."),
    realtime: bool = RealtimeOption,
    router: str | None = typer.Option(
        None,
        "--router",
        help="Join an existing Zenoh router (tcp/HOST:PORT) instead of hosting one on 127.0.0.1.",
    ),
    plots: bool = typer.Option(True, help="Draw the PNG plots at the end."),
    no_record: bool = typer.Option(False, "--no-record", help="Do not start the recorder (no DIR/run.mcap)."),
    overrides: list[str] | None = SetOption,
    run_id: str | None = typer.Option(
        None,
        "--run-id",
        help="Key prefix swarm/<run-id>/ (default: a fresh random id); give one to let "
        "processes started elsewhere (swarm agent --run-id ...) join this run.",
    ),
    credentials: Path | None = typer.Option(
        None,
        "--credentials",
        help="Turn on authentication and access control with this credentials file (swarm "
        "credentials writes one); the same as security.enabled and security.credentials_file.",
    ),
    fault: list[str] | None = typer.Option(
        None,
        "--fault",
        help="Inject a fault (repeatable), added to the mission's own: kill:AGENT@T, freeze:AGENT@T+D, "
        "link-down:A-B@T+D, solver-fail:AGENT@T+D, drop-coordinator@T (seconds of mission time).",
    ),
    spawn: str = typer.Option(
        DEFAULT_SPAWN,
        "--spawn",
        help="How the processes start: fork-server (forked from one process that has done the "
        "imports once) or exec (a fresh interpreter each).",
    ),
    live: bool = LiveOption,
    live_host: str = LiveHostOption,
    live_port: int = LivePortOption,
    live_wait_client: float = LiveWaitOption,
) -> None:
    """Run a mission as separate OS processes over Zenoh: coordinator, link emulator, one per AUV,
    and the recorder (DIR/run.mcap)."""
    from swarm.runtime.commands import run_session
    from swarm.runtime.spawner import SPAWN_METHODS, start_fork_server

    if spawn not in SPAWN_METHODS:
        _error(f"--spawn {spawn!r}: choose one of {', '.join(SPAWN_METHODS)}")
        raise typer.Exit(code=2)
    if live and no_record:
        _error("--live serves the recorder's channels: it cannot go with --no-record")
        raise typer.Exit(code=2)
    if live_wait_client > 100:  # the recorder announces itself only then
        limit = "at most 100 s (the coordinator's start-up limit is 120 s)"
        _error(f"--live-wait-client {live_wait_client:g}: {limit}")
        raise typer.Exit(code=2)
    settings = _live_settings(live, live_host, live_port, live_wait_client)
    if spawn == "fork-server":
        start_fork_server()  # it imports on the other core while this one loads the mission
    if credentials is not None:
        overrides = [
            *(overrides or []),
            "security.enabled=true",
            f"security.credentials_file={credentials.resolve()}",
        ]
    mission = _load(mission_file, overrides, fault, runs=True)
    if run_id is not None:
        from swarm.wire.keys import Keys

        try:
            Keys(run_id)
        except ValueError as exc:
            _error(str(exc))
            raise typer.Exit(code=2) from None
    dt = mission.timing.control_dt_s
    if settings is not None:
        where = f"ws://{settings.host}:{settings.port}" if settings.port else f"{out}/logs/recorder.log"
        console.print(f"live: {where} (open a Foxglove WebSocket connection)")
    with mission_progress(f"{mission.name} (processes)", mission.n_steps, dt) as progress:
        result = run_session(
            mission,
            mission_file,
            out,
            realtime=realtime,
            router=router,
            plots=plots,
            record=not no_record,
            run_id=run_id,
            spawn_method=spawn,
            progress=progress,
            recorder_flags=settings.flags() if settings is not None else (),
        )
    outcome = result.outcome
    console.print(
        f"ran {max(outcome.steps_recorded.values()) * dt:.1f} s in {outcome.wall_s:.1f} s of wall time"
    )
    _print_results(out, result.summary, result.plots)
    if not no_record:
        console.print(f"recording: {out / 'run.mcap'} (swarm replay, or open it in Foxglove)")
    if not result.complete:
        console.print(
            f"[bold red]run incomplete:[/] steps recorded {outcome.steps_recorded}, failed {result.failed}"
        )
        raise typer.Exit(code=1)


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


if __name__ == "__main__":  # pragma: no cover
    main()
