"""The commands that fly or prepare a mission: ``simulate``, ``run``, ``validate``, ``schema``,
``compile`` and ``credentials``.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer

from swarm.cli._app import (
    LiveHostOption,
    LiveOption,
    LivePortOption,
    LiveWaitOption,
    RealtimeOption,
    SetOption,
    _error,
    _live_settings,
    _load,
    _output_directory,
    _print_results,
    _write,
    app,
    console,
    mission_progress,
)
from swarm.runtime.spawner import DEFAULT_SPAWN


@app.command()
def simulate(
    mission_file: Path = typer.Argument(..., help="Mission file (YAML)."),
    out: Path = typer.Option(Path("runs/simulate"), "--out", "-o", help="Output directory."),
    steps: int | None = typer.Option(
        None, min=1, help="Stop after this many control steps (default: the whole mission)."
    ),
    plots: bool = typer.Option(True, help="Draw the PNG plots at the end."),
    overrides: list[str] | None = SetOption,
    live: bool = LiveOption,
    live_host: str = LiveHostOption,
    live_port: int = LivePortOption,
    live_wait_client: float = LiveWaitOption,
) -> None:
    """Run a mission in one process (every agent, its plant, the channel model) and write results.
    Ctrl-C stops it after the step under way and writes the results of the steps flown
    (summary.json: ``complete`` false), then exits 130."""
    from agents.compiled.codegen import stop_compiling
    from swarm.runtime.commands import finish_results, flight_extent
    from swarm.runtime.interrupt import Interrupt
    from swarm.sim.simulate import simulate as run_simulation

    mission = _load(mission_file, overrides, runs=True)
    _output_directory(out)
    if mission.process_faults():
        labels = [f.label() for f in mission.process_faults()]
        _error(f"{mission_file}: faults {labels} act on processes; use swarm run")
        raise typer.Exit(code=2)
    settings = _live_settings(live, live_host, live_port, live_wait_client)
    total = mission.n_steps if steps is None else min(steps, mission.n_steps)
    dt = mission.timing.control_dt_s
    with contextlib.ExitStack() as stack:
        # Asked to stop while a first run compiles (minutes), it stops compiling too.
        interrupt = stack.enter_context(Interrupt(on_request=stop_compiling))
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
                mission,
                out,
                mission_path=mission_file,
                progress=progress,
                steps=steps,
                on_step=on_step,
                stop=lambda: interrupt.requested,
            )
        console.print(f"simulated {result.steps * dt:.1f} s in {result.wall_s:.1f} s of wall time")
        # An interrupt after the last step (while the results are written) cut nothing short.
        interrupted = interrupt.name if result.stopped else None
        extra = {"wall_s": result.wall_s, "links": result.links}
        if result.codec:
            extra["codec"] = result.codec
        extra.update(flight_extent(mission, result.steps, result.steps >= mission.n_steps, interrupted))
        finished = finish_results(out, extra, plots=plots)
        _print_results(out, finished.summary, finished.plots)
    if interrupted is not None:
        console.print(
            f"[bold red]simulation interrupted[/] ({interrupt.name}) at t = {result.steps * dt:.1f} s: "
            "the results are of the steps flown (summary.json: complete false)"
        )
        raise typer.Exit(code=interrupt.exit_code)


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
    _output_directory(out)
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
    if result.interrupted is not None:
        reached = result.summary.get("mission_time_reached_s") or 0.0
        console.print(
            f"[bold red]run interrupted[/] ({result.interrupted}) at t = {reached:.1f} s: "
            f"the results are of the steps flown (summary.json: complete false)"
        )
        raise typer.Exit(code=result.exit_code)
    if not result.complete:
        console.print(
            f"[bold red]run incomplete:[/] steps recorded {outcome.steps_recorded}, failed {result.failed}"
        )
        raise typer.Exit(code=1)




