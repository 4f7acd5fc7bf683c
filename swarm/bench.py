"""``swarm bench``: the solver paths measured side by side, and the runtime at scale.

Three measurements, printed as tables and returned as one JSON-ready dict:

- **solvers**: the same closed loop (the paper mission's leader and first follower, its first
  ``duration_s`` seconds: the start transient, the formation change at 30 s and the obstacle on
  the leader's path at 40 s) run with each solver path, one after the other in this process
  (the optional acados peer in a process of its own, since its HPIPM and the rti path's cannot
  share one). For each path: the controller step time (parameter packing, solve and
  extraction, from the controller's own clock, every step; the converged solve before the
  mission clock starts is reported apart; acados' own solve time beside it), fallbacks, steps
  without a command, tracking RMS and obstacle clearance; and ``ratio_median`` = baseline
  median / fast median.
- **paper run**: ``swarm run`` of the whole mission on the fast path, as a user types it, in a
  fresh interpreter: its wall time from the command's start to its exit, split into start-up,
  mission loop and end by the ticks in its run.mcap; after the solver comparison (a warm solver
  cache) and, on request, once more on an empty cache (compilation included).
- **scale**: the lockstep multi-process runtime (``swarm run``) on generated chains of n AUVs;
  for each n, the real-time factor (simulated seconds per wall-clock second of the mission loop,
  from the first step every agent reported to the last) and the whole run's wall time.

Every result also says which machine it comes from (``host``: CPU model, cores, Python, and the
time of a fixed pure-Python calibration loop), so that figures from two machines, or from one
machine under two loads, can be told apart. ``bench_markdown`` renders a result as the
generated page ``docs/benchmarks.md`` (``swarm bench-report``), with the same tables as
``print_bench``.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.vehicle.model import INPUT_NAMES
from swarm.mission import Mission, dump_mission, load_mission, mission_from_dict
from swarm.results import compute_summary, load_run
from swarm.wire.keys import TICK_PATH

DEFAULT_MISSION = Path(__file__).resolve().parent.parent / "mission_files" / "paper.yaml"
SOLVERS = ("baseline", "rti")
PEER_SOLVER = "acados"
"""The optional peer column: compared by default where acados is installed."""
OWN_PROCESS_SOLVERS = frozenset({PEER_SOLVER})
"""Paths run in a process of their own: acados' HPIPM and the rti path's cannot share one."""


CALIBRATION_ITERATIONS = 500_000
CALIBRATION_REPEATS = 5
CALIBRATION_RESULT = 39_698
"""What ``calibration_work()`` returns. Another value means the loop's work was changed, and its
times are no longer comparable with earlier ones."""


def calibration_work(iterations: int = CALIBRATION_ITERATIONS) -> int:
    """A fixed amount of pure-Python work (integer arithmetic, a dict store, a loop), the kind of
    interpreter work the runtime's own code does between the compiled calls; deterministic."""
    table: dict[int, int] = {}
    acc = 0
    for i in range(iterations):
        acc = (acc * 31 + i) % 1_000_003
        table[i & 1023] = acc
    return acc + len(table)


def calibration_ms(repeats: int = CALIBRATION_REPEATS) -> float:
    """The best of ``repeats`` timings [ms] of ``calibration_work()`` (perf_counter): how fast
    this interpreter, on this machine, under its present load, runs Python."""
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        done = calibration_work()
        best = min(best, time.perf_counter() - started)
        if done != CALIBRATION_RESULT:
            raise RuntimeError(f"calibration_work() returned {done}, not {CALIBRATION_RESULT}")
    return best * 1000.0


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux, else what ``platform`` says)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def host_info() -> dict[str, Any]:
    """The machine a bench runs on: CPU model, logical cores (and those this process may use),
    the Python, and the calibration loop's time."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "calibration_ms": calibration_ms(),
        "calibration": f"swarm.bench.calibration_work, {CALIBRATION_ITERATIONS} iterations, "
        f"best of {CALIBRATION_REPEATS}",
    }


def host_line(host: dict[str, Any]) -> str:
    """``host_info()`` in one line."""
    cores = f"{host['cores']} cores"
    if host.get("cores_usable") not in (None, host["cores"]):
        cores += f" ({host['cores_usable']} usable)"
    return (
        f"host: {host['cpu']}, {cores}, {host['python']}; "
        f"calibration loop {host['calibration_ms']:.1f} ms ({host['calibration']})"
    )


def default_solvers() -> tuple[str, ...]:
    from agents.control.acados_rti import acados_installed

    return SOLVERS + ((PEER_SOLVER,) if acados_installed() else ())


def excerpt(mission: Mission, duration_s: float, n_agents: int) -> Mission:
    """The first ``n_agents`` of the chain and the first ``duration_s`` seconds of ``mission``."""
    keep = mission.chain_order()[:n_agents]
    data = mission.model_dump(mode="json")
    data["team"] = [vehicle for vehicle in data["team"] if vehicle["id"] in keep]
    for segment in data["formation"]:
        segment["vectors"] = {k: v for k, v in segment["vectors"].items() if k in keep}
    data["duration_s"] = min(duration_s, mission.duration_s)
    data["name"] = f"{mission.name}-excerpt"
    return mission_from_dict(data)


def _percentiles(values: np.ndarray) -> dict[str, float | None]:
    if values.size == 0:
        return {"median": None, "p95": None, "p99": None, "max": None}
    return {
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "p99": float(np.percentile(values, 99)),
        "max": float(np.max(values)),
    }


def path_figures(run_dir: Path) -> dict[str, Any]:
    """One solver path's figures, from its run directory."""
    run = load_run(run_dir)
    summary = compute_summary(run)
    step_ms, missing = [], 0
    for columns in run.agents.values():
        step_ms.append(columns["solve_ms"])
        tau = np.column_stack([columns[f"tau_{axis}"] for axis in INPUT_NAMES])
        missing += int(np.count_nonzero(~np.isfinite(tau).all(axis=1)))
    agents = summary["agents"]
    failures = sum(agent["solver"]["failures"] for agent in agents.values())
    rms = {agent_id: agents[agent_id]["rms_tracking_error_m"] for agent_id in agents}
    squares = [value**2 for value in rms.values() if value is not None]
    return {
        "step_ms": _percentiles(np.concatenate(step_ms)),
        "steps": int(sum(len(columns["solve_ms"]) for columns in run.agents.values())),
        "failures": failures,
        "steps_without_command": missing,
        "rms_tracking_error_m": float(np.sqrt(np.mean(squares))) if squares else None,
        "rms_tracking_error_by_agent_m": rms,
        "min_obstacle_clearance_m": summary["team"]["min_obstacle_clearance_m"],
        "min_inter_agent_distance_m": summary["team"]["min_inter_agent_distance_m"],
    }


def compare_solvers(
    mission: Mission,
    out_dir: Path,
    solvers: Sequence[str] = SOLVERS,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Run ``mission`` once per solver path, one after the other, and compare them."""
    from swarm.sim.simulate import simulate

    figures: dict[str, Any] = {}
    for solver in solvers:
        data = mission.model_dump(mode="json")
        data["controller"]["solver"] = solver
        # The solve at t = 0 is one of the figures: solved here, never taken from the cache.
        data["controller"]["solver_options"]["reuse_first_solve"] = False
        variant = mission_from_dict(data)
        run_dir = out_dir / solver

        def report(step: int, total: int, _elapsed: float, solver: str = solver) -> None:
            if progress is not None:
                progress(solver, step, total)

        if solver in OWN_PROCESS_SOLVERS:
            report(0, 1, 0.0)
            figures[solver] = own_process_path(variant, run_dir)
            continue
        result = simulate(variant, run_dir, progress=report)
        figures[solver] = path_figures(run_dir) | simulation_figures(result)
    from agents.compiled import blasfeo

    out: dict[str, Any] = {
        "mission": mission.name,
        "duration_s": mission.duration_s,
        "blasfeo": blasfeo.load().name,
        "paths": figures,
    }
    measured = {solver: f for solver, f in figures.items() if "error" not in f}
    if "baseline" in measured and len(measured) > 1:
        base = measured["baseline"]["step_ms"]["median"]
        for solver in measured:
            if solver != "baseline":
                fast = measured[solver]["step_ms"]["median"]
                out[f"ratio_median_{solver}"] = base / fast if base and fast else None
        fast_solver = next(s for s in measured if s != "baseline")
        out["ratio_median"] = out[f"ratio_median_{fast_solver}"]
    return out


def simulation_figures(result: Any) -> dict[str, Any]:
    """What only the run itself knows: its wall time, the converged solve at t = 0, and the
    solver's own time where the path reports one."""
    internal = [ms for values in result.internal_solve_ms.values() for ms in values]
    return {
        "wall_s": result.wall_s,
        "initial_solve_ms": max(result.briefing_ms.values()),
        "internal_solve_ms": _percentiles(np.asarray(internal)) if internal else None,
    }


def own_process_path(mission: Mission, run_dir: Path) -> dict[str, Any]:
    """One solver path's closed loop in a fresh interpreter (``python -m swarm.bench``); its
    figures, or ``{"error": …}`` when it could not run (the reason is in ``path.log``)."""
    import json
    import subprocess
    import sys

    run_dir.mkdir(parents=True, exist_ok=True)
    mission_file = run_dir / "bench-mission.yaml"
    dump_mission(mission, mission_file)
    log_path = run_dir / "path.log"
    with open(log_path, "w") as log:
        code = subprocess.call(
            [sys.executable, "-m", "swarm.bench", str(mission_file), str(run_dir)], stdout=log, stderr=log
        )
    figures_file = run_dir / "path.json"
    if code != 0 or not figures_file.exists():
        lines = log_path.read_text().strip().splitlines()
        return {"error": f"exit {code}: {lines[-1] if lines else 'no output'} (see {log_path})"}
    return path_figures(run_dir) | json.loads(figures_file.read_text())


def _own_process_main(argv: Sequence[str]) -> int:
    """``python -m swarm.bench MISSION RUN_DIR``: the worker of ``own_process_path``."""
    import json

    from swarm.sim.simulate import simulate

    mission_file, run_dir = Path(argv[0]), Path(argv[1])
    result = simulate(load_mission(mission_file), run_dir)
    (run_dir / "path.json").write_text(json.dumps(simulation_figures(result)))
    return 0


def chain_mission(n: int, duration_s: float, solver: str = "rti") -> Mission:
    """A generated chain of ``n`` AUVs, 3 m apart in a line behind the head, following a straight
    reference at 0.5 m/s past one obstacle."""
    spacing = 3.0
    team = [{"id": "auv1", "initial_pose": [0, 0, 5, 0, 0, 0]}]
    for i in range(2, n + 1):
        team.append(
            {"id": f"auv{i}", "leader": f"auv{i - 1}", "initial_pose": [-(i - 1) * spacing, 0, 5, 0, 0, 0]}
        )
    vectors = {f"auv{i}": {"a": [-spacing, 0, 0, 0, 0, 0]} for i in range(2, n + 1)}
    data = {
        "version": 1,
        "name": f"chain{n}",
        "duration_s": duration_s,
        "team": team,
        "reference": [
            {"start_s": 0, "end_s": duration_s, "pose": {"a": [0, 0, 5, 0, 0, 0], "b": [0.5, 0, 0, 0, 0, 0]}}
        ],
        "formation": [{"start_s": 0, "end_s": duration_s, "vectors": vectors}] if n > 1 else [],
        "obstacles": [{"position": [6, 3, 5], "radius": 1.0}],
        "controller": {"solver": solver},
        "link": {"preset": "propagation"},
    }
    return mission_from_dict(data)


def scale_run(n: int, duration_s: float, out_dir: Path, solver: str = "rti") -> dict[str, Any]:
    """``swarm run`` (lockstep, separate processes) of ``chain_mission(n)``; the real-time factor
    of its mission loop."""
    from swarm.runtime.launcher import run_swarm

    mission = chain_mission(n, duration_s, solver)
    out_dir.mkdir(parents=True, exist_ok=True)
    mission_path = out_dir / "generated.yaml"
    dump_mission(mission, mission_path)
    marks: dict[str, float] = {}

    def progress(done: int, total: int, _elapsed: float) -> None:
        now = time.perf_counter()
        if done >= 1 and "first" not in marks:
            marks["first"] = now
        if done >= total:
            marks.setdefault("last", now)

    started = time.perf_counter()
    outcome = run_swarm(mission, mission_path, out_dir, progress=progress, record=False)
    wall = time.perf_counter() - started
    complete = min(outcome.steps_recorded.values()) == mission.n_steps
    loop_s = marks.get("last", np.nan) - marks.get("first", np.nan)
    simulated_s = (mission.n_steps - 1) * mission.timing.control_dt_s
    summary = compute_summary(load_run(out_dir)) if complete else None
    return {
        "n": n,
        "complete": complete,
        "simulated_s": simulated_s,
        "loop_wall_s": loop_s,
        "real_time_factor": simulated_s / loop_s if complete and loop_s > 0 else None,
        "run_wall_s": wall,
        "failures": sum(a["solver"]["failures"] for a in summary["agents"].values()) if summary else None,
        "min_inter_agent_distance_m": summary["team"]["min_inter_agent_distance_m"] if summary else None,
        "exit_codes": outcome.exit_codes,
    }


def tick_log_times(recording: Path) -> list[int]:
    """Log times [ns, Unix epoch] of every ``clock/tick`` in a run.mcap: when the recorder
    received them. The last is the stop tick."""
    from mcap.reader import make_reader

    with recording.open("rb") as stream:
        return [message.log_time for _, _, message in make_reader(stream).iter_messages(topics=[TICK_PATH])]


def paper_run(
    mission_path: Path, out_dir: Path, solver: str = "rti", cache: Path | None = None
) -> dict[str, Any]:
    """``swarm run MISSION --set controller.solver=SOLVER --out OUT_DIR`` as a user types it: a
    fresh interpreter, with the recorder and the plots, timed from the command's start to its
    exit. Its phases come from run.mcap's ticks: start-up (to the first tick), the mission loop
    (to the stop tick) and the end (to the exit). ``cache``: the solver cache it uses
    ($SWARM_CACHE_DIR; an empty folder measures a first run, compilation included; default: the
    usual one). ``cache`` in the result says what the folder held before the run: ``empty`` (no
    compiled solver) or ``warm``."""
    import subprocess
    import sys

    from agents.compiled.codegen import CACHE_ENV, LIBRARY_SUFFIX, cache_dir

    env = dict(os.environ)
    if cache is not None:
        env[CACHE_ENV] = str(cache)
    folder = cache if cache is not None else cache_dir()
    held = "warm" if folder.is_dir() and any(folder.glob(f"*{LIBRARY_SUFFIX}")) else "empty"
    console_script = Path(sys.executable).with_name("swarm")  # what `swarm` is, in this environment
    command = [str(console_script)] if console_script.is_file() else [sys.executable, "-m", "swarm.cli"]
    argv = [
        *command,
        "run",
        str(mission_path),
        "--set",
        f"controller.solver={solver}",
    ]
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    log = out_dir.parent / f"{out_dir.name}.log"
    started_ns = time.time_ns()
    with log.open("wb") as output:
        exit_code = subprocess.run(
            [*argv, "--out", str(out_dir)], stdout=output, stderr=subprocess.STDOUT, env=env, check=False
        ).returncode
    ended_ns = time.time_ns()
    recording = out_dir / "run.mcap"
    ticks = tick_log_times(recording) if recording.exists() else []
    phases = {"start_s": None, "loop_s": None, "end_s": None}
    if len(ticks) >= 2:
        phases = {
            "start_s": (ticks[0] - started_ns) / 1e9,
            "loop_s": (ticks[-1] - ticks[0]) / 1e9,
            "end_s": (ended_ns - ticks[-1]) / 1e9,
        }
    return {
        "command": " ".join(["swarm", *argv[len(command) :]]),
        "solver": solver,
        "cache": held,
        "first_solves_cached": _first_solves_cached(out_dir),
        "cache_dir": str(folder),
        "exit_code": exit_code,
        "wall_s": (ended_ns - started_ns) / 1e9,
        **phases,
        "ticks": len(ticks),
        "log": str(log),
    }


def _first_solves_cached(run_dir: Path) -> str | None:
    """How many of the run's vehicles took their converged first solve from the solver cache
    (``solver_options.reuse_first_solve``), as "k/n", from its summary.json; None without one."""
    import json

    try:
        stats = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))["process_stats"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    vehicles = [v for k, v in stats.items() if k.startswith("agent/") and isinstance(v, dict)]
    return f"{sum(bool(v.get('first_solve_cached')) for v in vehicles)}/{len(vehicles)}"


def bench(
    mission_path: Path = DEFAULT_MISSION,
    duration_s: float = 45.0,
    solvers: Sequence[str] | None = None,
    scale: Sequence[int] = (3, 5, 10, 20),
    scale_duration_s: float = 10.0,
    out_dir: Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    paper_runs: int = 1,
    cold_paper_run: bool = False,
) -> dict[str, Any]:
    """``paper_runs`` whole runs of ``mission_path`` on the fast path (``paper_run``) after the
    solver comparison has filled the solver cache, and with ``cold_paper_run`` one more on an
    empty cache. ``solvers``: by default ``default_solvers()``. The result's ``host`` is taken
    first, on the machine as the bench finds it."""
    solvers = default_solvers() if solvers is None else solvers
    host = host_info()
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as scratch:
        root = out_dir or Path(scratch)
        mission = excerpt(load_mission(mission_path), duration_s, n_agents=2)
        result = {"host": host, **compare_solvers(mission, root / "solvers", solvers, progress)}
        fast = [s for s in solvers if s != "baseline" and s not in OWN_PROCESS_SOLVERS]
        result["paper_runs"] = []
        runs = [(f"paper run {i + 1}", False) for i in range(paper_runs if fast else 0)]
        if fast and cold_paper_run:
            runs.append(("paper run, empty solver cache", True))
        for i, (label, cold) in enumerate(runs):
            if progress is not None:
                progress(label, 0, 1)
            cache = None
            if cold:  # a new folder each time: one left in an --out used before is filled
                root.mkdir(parents=True, exist_ok=True)
                cache = Path(tempfile.mkdtemp(prefix="empty-cache-", dir=root))
            result["paper_runs"].append(paper_run(mission_path, root / f"paper{i + 1}", fast[0], cache))
        result["scale"] = []
        for n in scale:
            if progress is not None:
                progress(f"scale n={n}", 0, 1)
            result["scale"].append(scale_run(n, scale_duration_s, root / f"scale{n}"))
    return result


def _fixed(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def _cell(cell: Callable[[dict], str], figures: dict[str, Any]) -> str:
    return "n/a" if "error" in figures else cell(figures)


@dataclass
class FigureTable:
    """One table of a bench result, as text, for the console (``print_bench``) and the page
    (``bench_markdown``) alike."""

    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)
    labelled: bool = False
    """The first column names the rows (left-aligned); every other column is right-aligned."""
    notes: list[tuple[str, bool]] = field(default_factory=list)
    """Lines that follow the table, each with whether the console may highlight it."""


def bench_tables(result: dict[str, Any]) -> list[FigureTable]:
    """The tables of a bench result: the solver paths, the paper runs, the scale runs (each
    where the result has it)."""
    paths = result["paths"]
    solvers = FigureTable(
        f"solver paths: {result['mission']}, {result['duration_s']:g} s, leader + follower",
        ["figure", *paths],
        labelled=True,
    )
    rows: list[tuple[str, Callable[[dict], str]]] = [
        ("step median [ms]", lambda f: _fixed(f["step_ms"]["median"])),
        ("step p95 [ms]", lambda f: _fixed(f["step_ms"]["p95"])),
        ("step p99 [ms]", lambda f: _fixed(f["step_ms"]["p99"])),
        ("step max [ms]", lambda f: _fixed(f["step_ms"]["max"])),
        ("solve at t = 0 [ms]", lambda f: _fixed(f["initial_solve_ms"])),
        ("steps", lambda f: str(f["steps"])),
        ("fallbacks", lambda f: str(f["failures"])),
        ("steps without a command", lambda f: str(f["steps_without_command"])),
        ("RMS tracking error [m]", lambda f: _fixed(f["rms_tracking_error_m"])),
        ("min obstacle clearance [m]", lambda f: f"{f['min_obstacle_clearance_m']:+.3f}"),
        ("min inter-agent distance [m]", lambda f: f"{f['min_inter_agent_distance_m']:.3f}"),
        ("wall time [s]", lambda f: f"{f['wall_s']:.1f}"),
    ]
    if any(figures.get("internal_solve_ms") for figures in paths.values()):
        # acados' own time, apart from its Python interface's set/get calls in the step.
        rows.insert(
            4,
            (
                "of which the solver's own [ms]",
                lambda f: _fixed(f["internal_solve_ms"]["median"]) if f.get("internal_solve_ms") else "",
            ),
        )
    solvers.rows = [[label, *(_cell(cell, paths[solver]) for solver in paths)] for label, cell in rows]
    for solver, figures in paths.items():
        if "error" in figures:
            solvers.notes.append((f"{solver}: not measured: {figures['error']}", False))
    if result.get("ratio_median") is not None:
        solvers.notes.append(
            (f"ratio_median (baseline median / fast median) = {result['ratio_median']:.1f}", True)
        )
    if result.get("blasfeo"):
        solvers.notes.append((f"HPIPM's BLASFEO: {result['blasfeo']}", True))
    tables = [solvers]
    if result.get("paper_runs"):
        runs = FigureTable(
            f"paper run: {result['paper_runs'][0]['command']}",
            [
                "solver cache",
                "first solves cached",
                "whole run [s]",
                "start-up [s]",
                "mission loop [s]",
                "end [s]",
                "exit",
            ],
        )
        for row in result["paper_runs"]:
            runs.rows.append(
                [
                    row["cache"],
                    row.get("first_solves_cached") or "—",
                    f"{row['wall_s']:.1f}",
                    *(_fixed(row[phase]) for phase in ("start_s", "loop_s", "end_s")),
                    str(row["exit_code"]),
                ]
            )
        tables.append(runs)
    if result.get("scale"):
        scale = FigureTable(
            "scale: swarm run, lockstep, chain of n AUVs",
            ["n", "simulated [s]", "mission loop [s]", "real-time factor", "whole run [s]", "fallbacks"],
        )
        for row in result["scale"]:
            rtf = row["real_time_factor"]
            scale.rows.append(
                [
                    str(row["n"]),
                    f"{row['simulated_s']:.1f}",
                    f"{row['loop_wall_s']:.1f}",
                    "incomplete" if rtf is None else f"{rtf:.2f}",
                    f"{row['run_wall_s']:.1f}",
                    str(row["failures"]),
                ]
            )
        tables.append(scale)
    return tables


def print_bench(result: dict[str, Any], console: Any) -> None:
    """The bench's tables on a rich console; the units' brackets ("[ms]") are shown as written,
    not taken for markup."""
    from rich.markup import escape
    from rich.table import Table

    if result.get("host"):
        console.print(escape(host_line(result["host"])), highlight=False)
    for figures in bench_tables(result):
        table = Table(title=figures.title)
        for index, column in enumerate(figures.columns):
            table.add_column(escape(column), justify="left" if figures.labelled and index == 0 else "right")
        for row in figures.rows:
            table.add_row(*(escape(cell) for cell in row))
        console.print(table)
        for note, highlight in figures.notes:
            console.print(escape(note), highlight=highlight)


BENCHMARKS_PAGE = "docs/benchmarks.md"
"""Where the generated page is kept, relative to the repository's root."""
BENCH_REPORT_COMMAND = f"swarm bench-report BENCH_JSON --out {BENCHMARKS_PAGE}"


def _markdown_cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def bench_markdown(result: dict[str, Any]) -> str:
    """A bench result (``swarm bench --json``) as the page ``docs/benchmarks.md``: the host, then
    every table ``print_bench`` prints, with the lines that follow them."""
    lines = [
        f"<!-- Generated by `{BENCH_REPORT_COMMAND}`; do not edit by hand. -->",
        "",
        "# Benchmarks",
        "",
        f"Generated by `{BENCH_REPORT_COMMAND}`, BENCH_JSON being what `swarm bench --json` "
        "printed (`swarm bench --markdown FILE` writes the page at once); do not edit it by hand. "
        "What each figure measures: `swarm/bench.py`.",
    ]
    if result.get("host"):
        lines += ["", f"**{host_line(result['host'])}**"]
    for figures in bench_tables(result):
        align = ["---:"] * len(figures.columns)
        if figures.labelled:
            align[0] = "---"
        lines += [
            "",
            f"## {_markdown_cell(figures.title)}",
            "",
            "| " + " | ".join(_markdown_cell(column) for column in figures.columns) + " |",
            "|" + "|".join(align) + "|",
            *("| " + " | ".join(_markdown_cell(cell) for cell in row) + " |" for row in figures.rows),
        ]
        if figures.notes:
            lines += ["", *(f"- {_markdown_cell(note)}" for note, _ in figures.notes)]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    sys.exit(_own_process_main(sys.argv[1:]))
