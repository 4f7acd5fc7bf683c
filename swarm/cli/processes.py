"""The commands that are one process of a run (``agent``, ``link-emulator``, ``coordinator``,
``record``), as ``swarm run`` starts them or docker compose does, and the ``router``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from swarm.cli._app import (
    ConnectOption,
    LiveHostOption,
    LiveOption,
    LivePortOption,
    LiveWaitOption,
    MissionOption,
    RealtimeOption,
    RunIdOption,
    SetOption,
    _output_directory,
    _process_context,
    app,
    console,
)
from swarm.wire.keys import COORDINATOR_ID, EMULATOR_ID, RECORDER_ID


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
    _output_directory(out)
    if overrides:  # the recording keeps the mission that was flown, overrides applied
        from swarm.mission import dump_mission

        mission_file = out / "mission.yaml"
        dump_mission(mission, mission_file)
    settings = None
    if live:
        from swarm.runtime.live import LiveSettings

        settings = LiveSettings(live_host, live_port, live_wait_client)
    code = run_recorder(mission, mission_file, keys, bus, out, realtime, await_summary, live=settings)
    raise typer.Exit(code=code)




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




