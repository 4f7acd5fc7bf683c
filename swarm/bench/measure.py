"""The measurements of ``swarm bench``: the solver paths' closed loops, whole ``swarm run``s of the
paper mission, and chains of n AUVs (what each measures: ``swarm.bench``).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.vehicle.model import INPUT_NAMES
from swarm.bench.host import host_info
from swarm.bench.usage import TreeUsage
from swarm.mission import Mission, dump_mission, load_mission, mission_from_dict
from swarm.results import compute_summary, load_run
from swarm.wire.keys import TICK_PATH

DEFAULT_MISSION = Path(__file__).resolve().parents[2] / "mission_files" / "paper.yaml"
SOLVERS = ("baseline", "rti")
PEER_SOLVER = "acados"
"""The optional peer column: compared by default where acados is installed."""
OWN_PROCESS_SOLVERS = frozenset({PEER_SOLVER})
"""Paths run in a process of their own: acados' HPIPM and the rti path's cannot share one."""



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
    percentiles = _percentiles(np.concatenate(step_ms))
    median, p99 = percentiles["median"], percentiles["p99"]
    return {
        "step_ms": percentiles,
        "p99_over_median": p99 / median if median and p99 is not None else None,
        "steps": int(sum(len(columns["solve_ms"]) for columns in run.agents.values())),
        "failures": failures,
        "steps_without_command": missing,
        "rms_tracking_error_m": float(np.sqrt(np.mean(squares))) if squares else None,
        "rms_tracking_error_by_agent_m": rms,
        "min_obstacle_clearance_m": summary["team"]["min_obstacle_clearance_m"],
        "min_inter_agent_distance_m": summary["team"]["min_inter_agent_distance_m"],
    }


FAST_PATH_RUNS = 3
"""How many times ``swarm bench`` flies each fast path's closed loop (``compare_solvers``)."""


def compare_solvers(
    mission: Mission,
    out_dir: Path,
    solvers: Sequence[str] = SOLVERS,
    progress: Callable[[str, int, int], None] | None = None,
    fast_path_runs: int = 1,
) -> dict[str, Any]:
    """Run ``mission`` once per solver path, one after the other, and compare them.

    ``fast_path_runs``: each path but the baseline flies the closed loop that many times, the
    first before the baseline and the others after it, and its step times are those of every
    run together. The baseline's run lasts minutes and a fast path's seconds: a slow spell of a
    shared host that lasts seconds would otherwise fall on one fast run whole and set its median
    (CPython's calibration loop does not see it: it is the compiled code that slows). The runs
    are the same closed loop (deterministic), so the other figures are the first run's;
    ``step_ms_median_by_run`` keeps each run's own median."""
    from swarm.sim.simulate import simulate

    if fast_path_runs < 1:
        raise ValueError(f"fast_path_runs must be at least 1, not {fast_path_runs}")
    fast = [solver for solver in solvers if solver != "baseline"]
    schedule = [(solver, 0) for solver in fast]
    if "baseline" in solvers:
        schedule.append(("baseline", 0))
    schedule += [(solver, run) for run in range(1, fast_path_runs) for solver in fast]
    runs: dict[str, list[tuple[Path, dict[str, Any]]]] = {}
    for solver, run in schedule:
        data = mission.model_dump(mode="json")
        data["controller"]["solver"] = solver
        # The solve at t = 0 is one of the figures: solved here, never taken from the cache.
        data["controller"]["solver_options"]["reuse_first_solve"] = False
        variant = mission_from_dict(data)
        run_dir = out_dir / (solver if run == 0 else f"{solver}-run{run + 1}")
        label = f"{solver} {run + 1}/{fast_path_runs}" if solver in fast and fast_path_runs > 1 else solver

        def report(step: int, total: int, _elapsed: float, label: str = label) -> None:
            if progress is not None:
                progress(label, step, total)

        if solver in OWN_PROCESS_SOLVERS:
            report(0, 1, 0.0)
            figures = own_process_path(variant, run_dir)
        else:
            result = simulate(variant, run_dir, progress=report)
            figures = path_figures(run_dir) | simulation_figures(result)
        runs.setdefault(solver, []).append((run_dir, figures))
    figures = {solver: _pooled(runs[solver]) for solver in solvers}
    from agents.compiled import blasfeo

    out: dict[str, Any] = {
        "mission": mission.name,
        "duration_s": mission.duration_s,
        "blasfeo": blasfeo.load().name,
        "blasfeo_overrides": list(blasfeo.overrides()),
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
    solver's own time where the path reports one (``internal_solve_ms``, and every value of it
    for ``_pooled``)."""
    internal = [ms for values in result.internal_solve_ms.values() for ms in values]
    return {
        "wall_s": result.wall_s,
        "initial_solve_ms": max(result.briefing_ms.values()),
        "internal_solve_ms": _percentiles(np.asarray(internal)) if internal else None,
        INTERNAL_VALUES: internal,
    }


INTERNAL_VALUES = "internal_solve_ms_values"
"""The key under which a run's figures carry every internal solve time until ``_pooled`` takes
them out (they are not reported)."""


def _pooled(runs: list[tuple[Path, dict[str, Any]]]) -> dict[str, Any]:
    """One path's figures from its runs (run directory, figures): the first run's, with the step
    times and the solver's own times of all the runs together."""
    first = dict(runs[0][1])
    if "error" in first:
        return first
    measured = [(run_dir, figures) for run_dir, figures in runs if "error" not in figures]
    internal = [ms for _, figures in measured for ms in figures.get(INTERNAL_VALUES, [])]
    first.pop(INTERNAL_VALUES, None)
    if len(runs) == 1:
        return first
    step_ms = np.concatenate([_step_times(run_dir) for run_dir, _ in measured])
    percentiles = _percentiles(step_ms)
    first["step_ms"] = percentiles
    first["p99_over_median"] = (
        percentiles["p99"] / percentiles["median"] if percentiles["median"] and percentiles["p99"] else None
    )
    first["internal_solve_ms"] = _percentiles(np.asarray(internal)) if internal else None
    first["step_ms_median_by_run"] = [figures["step_ms"]["median"] for _, figures in measured]
    first["runs"] = len(measured)
    if len(measured) < len(runs):
        first["runs_failed"] = [figures["error"] for _, figures in runs if "error" in figures]
    return first


def _step_times(run_dir: Path) -> np.ndarray:
    """Every vehicle's step times [ms] of a run, one array."""
    run = load_run(run_dir)
    return np.concatenate([columns["solve_ms"] for columns in run.agents.values()])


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


def own_process_main(argv: Sequence[str]) -> int:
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
        # Which vehicles did not fly every step (a vehicle the coordinator declared lost, one that
        # exited early), with the steps each recorded.
        "incomplete_vehicles": {
            agent_id: steps for agent_id, steps in outcome.steps_recorded.items() if steps < mission.n_steps
        },
    }


def tick_log_times(recording: Path) -> list[int]:
    """Log times [ns, Unix epoch] of every ``clock/tick`` in a run.mcap: when the recorder
    received them. The last is the stop tick."""
    from mcap.reader import make_reader

    with recording.open("rb") as stream:
        return [message.log_time for _, _, message in make_reader(stream).iter_messages(topics=[TICK_PATH])]


def paper_run(
    mission_path: Path,
    out_dir: Path,
    solver: str = "rti",
    cache: Path | None = None,
    subcommand: str = "run",
) -> dict[str, Any]:
    """``swarm run MISSION --set controller.solver=SOLVER --out OUT_DIR`` as a user types it: a
    fresh interpreter, with the recorder and the plots, timed from the command's start to its
    exit. Its phases come from run.mcap's ticks: start-up (to the first tick), the mission loop
    (to the stop tick) and the end (to the exit). ``subcommand="simulate"``: ``swarm simulate``
    the same way (one process, no recorder: no run.mcap, so no phases). ``cache``: the solver cache it uses
    ($SWARM_CACHE_DIR; an empty folder measures a first run, compilation included; default: the
    usual one). ``cache`` in the result says what the folder held before the run: ``empty`` (no
    compiled solver) or ``warm``. ``cpu_s`` and ``voluntary_switches``: what all the command's
    processes used (``swarm.bench.usage``; None without Linux's /proc)."""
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
        subcommand,
        str(mission_path),
        "--set",
        f"controller.solver={solver}",
    ]
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    log = out_dir.parent / f"{out_dir.name}.log"
    started_ns = time.time_ns()
    with log.open("wb") as output:
        command_process = subprocess.Popen(
            [*argv, "--out", str(out_dir)], stdout=output, stderr=subprocess.STDOUT, env=env
        )
        usage = TreeUsage(command_process.pid).start()
        try:
            exit_code = command_process.wait()
        except BaseException:  # as subprocess.run does: the command does not outlive the bench
            command_process.kill()
            command_process.wait()
            raise
        finally:
            usage.stop()
    ended_ns = time.time_ns()
    used = usage.figures()
    recording = out_dir / "run.mcap"
    ticks = tick_log_times(recording) if recording.exists() else []
    summary = _run_summary(out_dir)
    phases: dict[str, float | None] = {"start_s": None, "loop_s": None, "end_s": None}
    if len(ticks) >= 2:
        phases = {
            "start_s": (ticks[0] - started_ns) / 1e9,
            "loop_s": (ticks[-1] - ticks[0]) / 1e9,
            "end_s": (ended_ns - ticks[-1]) / 1e9,
        }
    elif subcommand == "simulate":
        phases["loop_s"] = _simulated_loop_s(summary)
    return {
        "command": " ".join(["swarm", *argv[len(command) :]]),
        "subcommand": subcommand,
        "solver": solver,
        "cache": held,
        "first_solves_cached": _first_solves_cached(summary),
        "cache_dir": str(folder),
        "exit_code": exit_code,
        "wall_s": (ended_ns - started_ns) / 1e9,
        **phases,
        "cpu_s": used.cpu_s if used else None,
        "voluntary_switches": used.voluntary_switches if used else None,
        "processes": used.processes if used else None,
        "ticks": len(ticks),
        "log": str(log),
    }


def _run_summary(run_dir: Path) -> dict[str, Any]:
    """A finished command's summary.json; empty where there is none to read."""
    import json

    from swarm.results import SUMMARY_FILE

    try:
        summary = json.loads((run_dir / SUMMARY_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return summary if isinstance(summary, dict) else {}


def _simulated_loop_s(summary: dict[str, Any]) -> float | None:
    """``swarm simulate``'s mission loop [s]: its summary's ``wall_s``, timed from the first
    step (the vehicles briefed) to the last; None without one."""
    wall = summary.get("wall_s")
    return float(wall) if isinstance(wall, (int, float)) and not isinstance(wall, bool) else None


def _first_solves_cached(summary: dict[str, Any]) -> str | None:
    """How many of the run's vehicles took their converged first solve from the solver cache
    (``solver_options.reuse_first_solve``), as "k/n", from its summary; None without its
    processes' counters."""
    stats = summary.get("process_stats")
    if not isinstance(stats, dict):
        return None
    vehicles = [v for k, v in stats.items() if k.startswith("agent/") and isinstance(v, dict)]
    return f"{sum(bool(v.get('first_solve_cached')) for v in vehicles)}/{len(vehicles)}"


def interleaved_paper_runs(
    mission_path: Path,
    root: Path,
    solver: str,
    pairs: int,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``pairs`` pairs of ``swarm simulate`` and ``swarm run`` of the mission (``paper_run``),
    interleaved, the order swapped every pair (simulate first in the first), so that a drift in
    the host's load falls on both alike: the runs and the simulations, in the order run."""
    runs: list[dict[str, Any]] = []
    simulations: list[dict[str, Any]] = []
    for i in range(pairs):
        order = ("simulate", "run") if i % 2 == 0 else ("run", "simulate")
        for subcommand in order:
            if progress is not None:
                progress(f"paper {subcommand} {i + 1}", 0, 1)
            out = root / (f"paper{i + 1}" if subcommand == "run" else f"paper-simulate{i + 1}")
            figures = paper_run(mission_path, out, solver, subcommand=subcommand)
            (runs if subcommand == "run" else simulations).append(figures)
    return runs, simulations


def run_against_simulate(runs: list[dict[str, Any]], simulations: list[dict[str, Any]]) -> dict[str, Any]:
    """The medians of the whole commands' wall times [s] of the interleaved pairs that both
    exited 0, and ``ratio`` = run / simulate (below 1: the multi-process runtime gains from the
    cores); the same of their mission loops alone (``loop_ratio``), which leaves out what both
    commands do once (start-up, the converged first solves, the plots); and of the CPU time of all
    their processes (``cpu_ratio``: what the runtime's processes and messages add to the same
    flights, which the cores must also carry) with their voluntary context switches."""
    pairs = [(r, s) for r, s in zip(runs, simulations, strict=False) if r["exit_code"] == s["exit_code"] == 0]
    if not pairs:
        return {"pairs": 0, "run_wall_s": None, "simulate_wall_s": None, "ratio": None}
    run_wall = float(np.median([r["wall_s"] for r, _ in pairs]))
    simulate_wall = float(np.median([s["wall_s"] for _, s in pairs]))
    loops = [(r["loop_s"], s["loop_s"]) for r, s in pairs if r.get("loop_s") and s.get("loop_s")]
    run_loop = float(np.median([r for r, _ in loops])) if loops else None
    simulate_loop = float(np.median([s for _, s in loops])) if loops else None
    used = [(r, s) for r, s in pairs if r.get("cpu_s") and s.get("cpu_s")]
    run_cpu = float(np.median([r["cpu_s"] for r, _ in used])) if used else None
    simulate_cpu = float(np.median([s["cpu_s"] for _, s in used])) if used else None
    return {
        "pairs": len(pairs),
        "run_wall_s": run_wall,
        "simulate_wall_s": simulate_wall,
        "ratio": run_wall / simulate_wall,
        "run_loop_s": run_loop,
        "simulate_loop_s": simulate_loop,
        "loop_ratio": run_loop / simulate_loop if run_loop and simulate_loop else None,
        "run_cpu_s": run_cpu,
        "simulate_cpu_s": simulate_cpu,
        "cpu_ratio": run_cpu / simulate_cpu if run_cpu and simulate_cpu else None,
        "run_voluntary_switches": _median_count([r.get("voluntary_switches") for r, _ in used]),
        "simulate_voluntary_switches": _median_count([s.get("voluntary_switches") for _, s in used]),
    }


def _median_count(counts: list[int | None]) -> int | None:
    known = [count for count in counts if count is not None]
    return int(np.median(known)) if known else None


DEFAULT_SCALE = (3, 5, 10, 20, 50)


def bench(
    mission_path: Path = DEFAULT_MISSION,
    duration_s: float = 45.0,
    solvers: Sequence[str] | None = None,
    scale: Sequence[int] = DEFAULT_SCALE,
    scale_duration_s: float = 10.0,
    out_dir: Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    paper_runs: int = 1,
    cold_paper_run: bool = False,
    profile: bool = True,
    paper_simulate: bool = True,
    fast_path_runs: int = FAST_PATH_RUNS,
) -> dict[str, Any]:
    """``paper_runs`` whole runs of ``mission_path`` on the fast path (``paper_run``) after the
    solver comparison has filled the solver cache, each paired with a ``swarm simulate`` of the
    same mission (``interleaved_paper_runs``; not with ``paper_simulate=False``), and with
    ``cold_paper_run`` one more run on an empty cache. ``profile``: the rti path's closed loop
    once more, profiled (``swarm.bench.profile``), where rti is among ``solvers``.
    ``fast_path_runs``: how many times each fast path flies the solver comparison
    (``compare_solvers``).
    ``solvers``: by default ``default_solvers()``. The result's ``host`` is taken first, on the
    machine as the bench finds it; ``part_hosts`` has it again before each part (``solvers``,
    ``rti_profile``, ``paper``, ``scale``), its calibration loop timed anew."""
    solvers = default_solvers() if solvers is None else solvers
    host = host_info()
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as scratch:
        root = out_dir or Path(scratch)
        mission = excerpt(load_mission(mission_path), duration_s, n_agents=2)
        compared = compare_solvers(mission, root / "solvers", solvers, progress, fast_path_runs)
        result = {"host": host, **compared}
        # The host again before each later part: the load of a shared machine drifts over a bench.
        result["part_hosts"] = {"solvers": host}
        if profile and "rti" in solvers:
            from swarm.bench.profile import profile_rti

            if progress is not None:
                progress("rti profile", 0, 1)
            result["part_hosts"]["rti_profile"] = host_info()
            result["rti_profile"] = profile_rti(mission, root / "profile")
        fast = [s for s in solvers if s != "baseline" and s not in OWN_PROCESS_SOLVERS]
        count = paper_runs if fast else 0
        if count or (fast and cold_paper_run):
            result["part_hosts"]["paper"] = host_info()
        if paper_simulate:
            result["paper_runs"], result["paper_simulate_runs"] = interleaved_paper_runs(
                mission_path, root, fast[0] if fast else "rti", count, progress
            )
            result["paper_run_vs_simulate"] = run_against_simulate(
                result["paper_runs"], result["paper_simulate_runs"]
            )
        else:
            result["paper_runs"] = []
            for i in range(count):
                if progress is not None:
                    progress(f"paper run {i + 1}", 0, 1)
                result["paper_runs"].append(paper_run(mission_path, root / f"paper{i + 1}", fast[0]))
        if fast and cold_paper_run:
            if progress is not None:
                progress("paper run, empty solver cache", 0, 1)
            # A new folder each time: one left in an --out used before is filled.
            root.mkdir(parents=True, exist_ok=True)
            cache = Path(tempfile.mkdtemp(prefix="empty-cache-", dir=root))
            index = len(result["paper_runs"]) + 1
            result["paper_runs"].append(paper_run(mission_path, root / f"paper{index}", fast[0], cache))
        result["scale"] = []
        if scale:
            result["part_hosts"]["scale"] = host_info()
        for n in scale:
            if progress is not None:
                progress(f"scale n={n}", 0, 1)
            result["scale"].append(scale_run(n, scale_duration_s, root / f"scale{n}"))
    return result
