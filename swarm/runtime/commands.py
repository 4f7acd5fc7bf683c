"""The work behind the ``swarm`` commands, as plain functions: ``swarm.cli`` parses the arguments,
calls one of these and prints what it returns.

- ``finish_results`` and ``write_run_summary``: the end of a run directory (summary.json and the
  figures), for ``swarm simulate``, ``report`` and ``replay``; ``report_run`` for ``report``.
- ``run_session``: ``swarm run`` from a loaded mission to its results: the plot workers, the
  launcher (``swarm.runtime.launcher.run_swarm``), the summary with the faults seen, the figures.
- ``compile_mission``: ``swarm compile``, the solver cache filled for one mission.
- ``serve_router``: ``swarm router``, a Zenoh router until SIGTERM or SIGINT.

It lives in the runtime layer because ``swarm run`` needs the launcher and the plot workers, and
``swarm compile`` the vehicles' compiled functions (``agents.process``). Nothing here prints (but
for what the launcher and the plot workers themselves report on stderr) or ends the process: a
failure the user is to be told about is an exception or a field of the result. The heavier
imports are inside the functions, as in the CLI, so that importing this module costs nothing
for the commands that do not use them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarm.runtime.spawner import DEFAULT_SPAWN, SpawnMethod

if TYPE_CHECKING:
    from swarm.mission import Mission
    from swarm.results import Run
    from swarm.runtime.launcher import Progress, RunOutcome
    from swarm.runtime.plot_workers import PlotWorkers

RECORDED_SUMMARY_ONLY = ("mission", "team", "agents")
"""The keys of a summary.json that ``swarm report`` computes again from the time series; the
others (wall time, process stats, faults, ...) only the run itself knew, so they are kept."""


@dataclass
class RunResults:
    """What the end of a run directory left: its summary (as written to summary.json) and the
    figures drawn."""

    summary: dict[str, Any]
    plots: list[Path] = field(default_factory=list)
    """The PNGs drawn, in ``swarm.results.plots.FIGURES`` order; empty with the plots off."""


def write_run_summary(
    out: Path,
    extra: dict | None = None,
    from_run: Callable[[Run], dict] | None = None,
    run: Run | None = None,
) -> tuple[Run, dict]:
    """summary.json of the run in ``out`` (``run``: its time series, if already loaded), with
    ``extra`` and what ``from_run(run)`` adds; the run and the summary."""
    from swarm.results import compute_summary, load_run, write_summary

    run = run if run is not None else load_run(out)
    summary = compute_summary(run)
    if extra:
        summary.update(extra)
    if from_run is not None:
        summary.update(from_run(run))
    write_summary(out, summary)
    return run, summary


def finish_results(out: Path, extra: dict | None = None, plots: bool = True) -> RunResults:
    """summary.json of the run in ``out`` (with ``extra``) and, with ``plots``, its figures, drawn
    in this process."""
    run, summary = write_run_summary(out, extra)
    drawn: list[Path] = []
    if plots:
        from swarm.results.plots import make_plots  # matplotlib: only where this process draws

        drawn = make_plots(run, out)
    return RunResults(summary, drawn)


def report_run(run_dir: Path) -> RunResults:
    """``swarm report``: the run's summary computed again from its time series (keeping what only
    the run knew, from its summary.json if there is one) and its figures redrawn."""
    import json

    extra = {}
    summary_path = run_dir / "summary.json"
    if summary_path.exists():
        previous = json.loads(summary_path.read_text())
        extra = {k: v for k, v in previous.items() if k not in RECORDED_SUMMARY_ONLY}
    return finish_results(run_dir, extra)


@dataclass
class SessionResult:
    """What ``run_session`` leaves: the launcher's account of the run, its summary, and its
    figures."""

    outcome: RunOutcome
    summary: dict[str, Any]
    plots: list[Path] | Exception | None
    """The PNGs drawn; the exception that stopped them (for the caller to raise where it reports
    the figures, after the run's own lines); None with the plots off."""
    failed: dict[str, int | None]
    """Processes that exited with an error, but for the agents a ``kill`` fault ended on purpose."""
    complete: bool
    """No process failed and every agent not killed on purpose recorded every step."""
    interrupted: str | None = None
    """The signal (``SIGINT``, ``SIGTERM``) that stopped the run before its end, or None."""
    exit_code: int = 0
    """What ``swarm run`` is to exit with for ``interrupted`` (130 for SIGINT), else 0."""


def flight_extent(mission: Mission, steps_flown: int, complete: bool, interrupted: str | None) -> dict:
    """The summary's account of how much of the mission was flown: ``complete`` (every step, by
    every vehicle, and no process failed), ``interrupted`` (the signal that stopped it, or None)
    and ``mission_time_reached_s``, the mission time [s] up to which every vehicle still in the
    run had flown (its plant integrated): ``steps_flown`` control periods."""
    return {
        "complete": complete,
        "interrupted": interrupted,
        "mission_time_reached_s": round(steps_flown * mission.timing.control_dt_s, 9),
    }


@contextlib.contextmanager
def _plot_workers(plots: bool, launch: bool = True) -> Iterator[PlotWorkers | None]:
    if not plots:
        yield None
        return
    from swarm.runtime.plot_workers import PlotWorkers

    with PlotWorkers(launch=launch) as workers:
        yield workers


def run_session(
    mission: Mission,
    mission_path: Path,
    out: Path,
    *,
    realtime: bool = False,
    router: str | None = None,
    plots: bool = True,
    record: bool = True,
    run_id: str | None = None,
    spawn_method: SpawnMethod = DEFAULT_SPAWN,
    progress: Progress | None = None,
    recorder_flags: Sequence[str] = (),
) -> SessionResult:
    """``swarm run``: the mission's processes over Zenoh (``swarm.runtime.launcher.run_swarm``),
    then its summary.json (with the processes' counters and the faults seen) and, with ``plots``,
    its figures. ``router``: None joins the mission's ``network.router``, or hosts one on
    loopback when that is None too. ``progress(done, total, wall_s)`` is called as the
    telemetry comes in.

    The plot workers start with the mission clock, to import matplotlib while the run goes
    (``swarm.runtime.plot_workers``), not in the start-up, where they would take CPU from the
    vehicles' first solves. They are given the time series as soon as those are complete and
    draw while the processes exit and the summary is written; the figures are collected while
    the recorder finishes run.mcap, or, without the recorder, at the end."""
    from swarm.runtime.faults import fault_report
    from swarm.runtime.interrupt import Interrupt
    from swarm.runtime.launcher import run_swarm

    router = router or mission.network.router
    # Ctrl-C and SIGTERM stop the run and keep what was flown (swarm.runtime.interrupt), from
    # the start of the processes to the last figure.
    with Interrupt() as interrupt, _plot_workers(plots, launch=False) as plot_workers:

        def progress_and_plots(done: int, total: int, wall_s: float) -> None:
            if plot_workers is not None:
                plot_workers.launch()
            if progress is not None:
                progress(done, total, wall_s)

        written: list[tuple[Run, dict]] = []
        series: list[Run] = []

        def series_written(run: Run) -> None:
            # The figures need only the time series: the workers draw them while the processes
            # exit, the summary is written and the recording ends.
            series.append(run)
            if plot_workers is not None:
                plot_workers.start(series[0], out)

        drawn: list[list[Path] | Exception] = []

        def while_recording_ends() -> None:
            # The figures are collected while the recorder finishes run.mcap.
            if plot_workers is not None and series:
                try:
                    drawn.append(plot_workers.draw(series[0], out))
                except Exception as exc:  # raised by the caller where it reports the figures
                    drawn.append(exc)

        def finalize(outcome: RunOutcome) -> None:
            # Before the recorder ends: it attaches this summary.json to run.mcap. The recorder's
            # own exit code cannot be in it (see swarm.runtime.launcher).
            emulator_stats = outcome.stats.get("emulator/emulator", {})
            extra = {
                "wall_s": outcome.wall_s,
                "mode": "realtime" if realtime else "lockstep",
                "processes": outcome.processes,
                "exit_codes": outcome.exit_codes,
                "links": emulator_stats.get("links", {}),
                "process_stats": outcome.stats,
            }
            extra["lost_agents"] = outcome.stats.get("coordinator/coordinator", {}).get("lost", [])
            complete = _complete(outcome, mission.n_steps)
            extra.update(flight_extent(mission, outcome.live_steps, complete, outcome.interrupted))

            def faults_seen(run: Run) -> dict:
                return {"faults": fault_report(mission, outcome.stats, outcome.fault_log, run.agents)}

            written.append(write_run_summary(out, extra, faults_seen, series[0] if series else None))

        outcome = run_swarm(
            mission,
            mission_path,
            out,
            realtime=realtime,
            router=router,
            progress=progress_and_plots,
            record=record,
            finalize=finalize,
            run_id=run_id,
            series_written=series_written,
            while_recording_ends=while_recording_ends,
            spawn_method=spawn_method,
            recorder_flags=recorder_flags,
            interrupt=interrupt,
        )
        run, summary = written[0] if written else write_run_summary(out)
        figures: list[Path] | Exception | None = None
        if plots:
            if drawn:
                figures = drawn[0]
            else:  # no recorder (or no time series to hand over): the figures are collected now
                try:
                    figures = plot_workers.draw(run, out)
                except Exception as exc:  # raised by the caller where it reports the figures
                    figures = exc
    failed = _failed(outcome)
    # An interrupt once every step was in (while the figures were drawn) changed nothing.
    exit_code = interrupt.exit_code if outcome.interrupted else 0
    complete = _complete(outcome, mission.n_steps)
    return SessionResult(outcome, summary, figures, failed, complete, outcome.interrupted, exit_code)


def _failed(outcome: RunOutcome) -> dict[str, int | None]:
    """Processes that exited with an error, but for the agents a ``kill`` fault ended on purpose."""
    return {
        name: code
        for name, code in outcome.exit_codes.items()
        if code not in (0, None) and name not in outcome.killed
    }


def _complete(outcome: RunOutcome, n_steps: int) -> bool:
    """No process failed and every agent not killed on purpose recorded all ``n_steps`` steps."""
    return not _failed(outcome) and outcome.live_steps >= n_steps


@dataclass(frozen=True)
class Compiled:
    """Compiled functions in the solver cache."""

    names: tuple[str, ...]
    built: bool | None
    """True: compiled now; False: found in the cache; None: either (not told apart)."""


class CompileFailed(Exception):
    """A function of a mission that could not be compiled; the message says which and why."""


def compile_mission(mission: Mission) -> Iterator[Compiled]:
    """``swarm compile``: build into the solver cache (or find there) what a run of ``mission``
    would otherwise compile on its first step: the fast path's stage functions, acados' generated
    solver for a mission with ``solver: acados``, and the plant's, the estimator's and the safety
    filter's functions. Yields each as it is done; raises ``CompileFailed`` at the first that
    cannot be built."""
    from agents.compiled.codegen import CompilationError
    from agents.control.stage import compile_stage_library
    from agents.process import compile_step_functions
    from agents.spheres import cbf_slots
    from agents.vehicle.model import VehicleModel

    model = VehicleModel()
    n_slots = sum(cbf_slots(mission.controller))
    builders = [compile_stage_library]
    refused: tuple[type[Exception], ...] = (CompilationError,)
    if mission.controller.solver == "acados":
        from agents.control.acados_rti import AcadosUnavailable, compile_acados_solver

        builders.append(compile_acados_solver)
        refused += (AcadosUnavailable,)
    for build in builders:
        try:
            name, built = build(model, mission.controller, mission.timing.control_dt_s, n_slots)
        except refused as exc:
            raise CompileFailed(str(exc)) from None
        yield Compiled((name,), built)
    try:
        names = compile_step_functions(mission, model)
    except CompilationError as exc:
        raise CompileFailed(str(exc)) from None
    yield Compiled(tuple(names), None)


def serve_router(listen: list[str], listening: Callable[[], None] | None = None) -> None:
    """``swarm router``: a Zenoh router on ``listen`` (multicast scouting off) until SIGTERM or
    SIGINT; ``listening()`` is called once it listens."""
    import signal
    import threading

    from swarm.runtime.bus import BusConfig, open_session

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(BusConfig(mode="router", listen=listen))
    if listening is not None:
        listening()
    try:
        stop.wait()
    finally:
        session.close()
