"""The commands that read or serve what a run left: ``report``, ``replay``, ``serve``, ``bench``
and ``bench-report``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TextIO

import typer

from swarm.cli._app import (
    LiveHostOption,
    LivePortOption,
    _error,
    _live_settings,
    _load,
    _print_results,
    _write,
    app,
    console,
)


@app.command()
def bench(
    mission_file: Path | None = typer.Option(
        None,
        "--mission",
        help="Mission the solver comparison is cut from (default: the paper's, mission_files/paper.yaml "
        "beside the installed package).",
    ),
    duration: float | None = typer.Option(
        None, help="Seconds of the mission (leader + first follower) per path (default 45; --quick: 5)."
    ),
    solver: list[str] | None = typer.Option(
        None,
        "--solver",
        help="Solver paths to compare (default: baseline rti, and acados where installed; --quick: rti).",
    ),
    scale: str | None = typer.Option(
        None,
        help="Chain sizes of the scale run, comma-separated; '' for none (default 3,5,10,20,50; --quick: 3)",
    ),
    scale_duration: float | None = typer.Option(
        None, help="Mission length of each scale run, in s (default 10; --quick: 3)."
    ),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Keep the runs here (default: a temporary directory)."
    ),
    paper_runs: int | None = typer.Option(
        None,
        "--paper-runs",
        min=0,
        help="Whole `swarm run` runs of the mission on the fast path, timed, each in an interleaved pair "
        "with a `swarm simulate` of it (0: none; default 1; --quick: 0).",
    ),
    paper_simulate: bool = typer.Option(
        True, help="Pair each paper run with a `swarm simulate` of the same mission (run / simulate)."
    ),
    profile: bool = typer.Option(
        True, help="Profile the rti path's steps once more (the Python share, the tail's causes)."
    ),
    fast_path_runs: int | None = typer.Option(
        None,
        "--fast-path-runs",
        min=1,
        help="Closed loops of each fast path in the solver comparison, one before the baseline and the "
        "rest after it, their steps timed together (default 3; --quick: 1).",
    ),
    cold_paper_run: bool = typer.Option(
        False, "--cold-paper-run", help="One more whole run on an empty solver cache (compilation included)."
    ),
    quick: bool = typer.Option(
        False,
        "--quick",
        help="A short bench (seconds, not many minutes): the defaults marked --quick; "
        "options given still apply.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object on stdout."),
    markdown: Path | None = typer.Option(
        None, "--markdown", help="Also write the figures as the benchmarks page (docs/benchmarks.md)."
    ),
) -> None:
    """Measure the solver paths side by side on one closed loop, whole runs of the mission, and
    the runtime at scale."""
    import json

    from swarm.bench import (
        DEFAULT_MISSION,
        DEFAULT_SCALE,
        FAST_PATH_RUNS,
        bench_markdown,
        default_solvers,
        print_bench,
    )
    from swarm.bench import bench as run_bench
    from swarm.mission import ControllerSpec

    if mission_file is None:
        if not DEFAULT_MISSION.exists():
            # A wheel carries the package, not the repository's mission files.
            _error(f"no paper mission at {DEFAULT_MISSION}: pass one with --mission PATH")
            raise typer.Exit(code=2)
        mission_file = DEFAULT_MISSION

    allowed = ControllerSpec.model_fields["solver"].annotation.__args__
    duration = duration if duration is not None else (5.0 if quick else 45.0)
    scale = scale if scale is not None else ("3" if quick else ",".join(map(str, DEFAULT_SCALE)))
    scale_duration = scale_duration if scale_duration is not None else (3.0 if quick else 10.0)
    paper_runs = paper_runs if paper_runs is not None else (0 if quick else 1)
    fast_path_runs = fast_path_runs if fast_path_runs is not None else (1 if quick else FAST_PATH_RUNS)
    solvers = solver or (["rti"] if quick else list(default_solvers()))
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

    json_out = _stdout_for_data_only() if as_json else None
    result = run_bench(
        mission_file,
        duration,
        solvers,
        sizes,
        scale_duration,
        out,
        progress,
        paper_runs,
        cold_paper_run,
        profile=profile,
        paper_simulate=paper_simulate,
        fast_path_runs=fast_path_runs,
    )
    print_bench(result, console)
    if markdown is not None:
        _write(markdown, bench_markdown(json.loads(json.dumps(result, default=str))))
    if json_out is not None:
        json_out.write(json.dumps(result, indent=2, default=str) + "\n")
        json_out.flush()


def _stdout_for_data_only() -> TextIO:
    """Standard output kept for the data alone: returned as a stream of its own, while file
    descriptor 1 becomes standard error. Native libraries in this process write their logs to
    descriptor 1 (Zenoh's, through Rust's ``tracing``), which would otherwise land inside
    ``swarm bench --json > FILE``. Where standard output is a stream of its own, not descriptor 1
    (a test runner's capture), it is returned as it is."""
    try:
        on_descriptor = sys.stdout.fileno() == 1
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both of the last two
        on_descriptor = False
    if not on_descriptor:
        return sys.stdout
    sys.stdout.flush()
    data = os.fdopen(os.dup(1), "w", encoding="utf-8")
    os.dup2(2, 1)
    return data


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
def report(run_dir: Path = typer.Argument(..., help="A run directory written by simulate or run.")) -> None:
    """Redraw a run's plots and print its summary as a table."""
    if not (run_dir / "timeseries").is_dir():
        _error(f"{run_dir}: no timeseries/ directory (not a run directory)")
        raise typer.Exit(code=2)
    from swarm.runtime.commands import report_run

    finished = report_run(run_dir)
    _print_results(run_dir, finished.summary, finished.plots)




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




