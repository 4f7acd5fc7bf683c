"""``swarm bench``: the solver paths measured side by side, and the runtime at scale.

Four measurements, printed as tables and returned as one JSON-ready dict:

- **solvers**: the same closed loop (the paper mission's leader and first follower, its first
  ``duration_s`` seconds: the start transient, the formation change at 30 s and the obstacle on
  the leader's path at 40 s) run with each solver path, one after the other in this process
  (the optional acados peer in a process of its own, since its HPIPM and the rti path's cannot
  share one). For each path: the controller step time (parameter packing, solve and
  extraction, from the controller's own clock, every step; the converged solve before the
  mission clock starts is reported apart; acados' own solve time beside it), fallbacks, steps
  without a command, tracking RMS and obstacle clearance, and ``p99_over_median`` of the step
  time; and ``ratio_median`` = baseline median / fast median. Each fast path flies the closed
  loop ``FAST_PATH_RUNS`` times (``--fast-path-runs``), once before the baseline and the rest
  after it, and its step figures are those of all its loops' steps together
  (``step_ms_median_by_run`` keeps each loop's median): its loop lasts seconds against the
  baseline's minutes, and a slow spell of a shared host would otherwise set its median alone.
- **rti profile**: the rti path's closed loop once more, in this process, with its compiled calls
  timed (``swarm.bench.profile``): ``python_share``, the share of the step (controller step and
  safety filter) spent outside the CasADi map call, HPIPM and the filter's barrier function and
  QP; the step's p99 / median; and the steps above the p99 by cause (first steps, resets,
  on-change iterations, GC, more QP iterations, other).
- **paper run**: ``swarm run`` of the whole mission on the fast path, as a user types it, in a
  fresh interpreter: its wall time from the command's start to its exit, split into start-up,
  mission loop and end by the ticks in its run.mcap; after the solver comparison (a warm solver
  cache) and, on request, once more on an empty cache (compilation included). Each run is paired
  with a ``swarm simulate`` of the same mission, the pairs interleaved (the order swapped every
  pair): ``paper_run_vs_simulate`` is the ratio of their median wall times, run / simulate, and
  of the CPU time of all their processes (``cpu_ratio``, with their voluntary context switches,
  from ``swarm.bench.usage``).
- **scale**: the lockstep multi-process runtime (``swarm run``) on generated chains of n AUVs
  (3, 5, 10, 20 and 50 by default); for each n, the real-time factor (simulated seconds per
  wall-clock second of the mission loop, from the first step every agent reported to the last)
  and the whole run's wall time.

Every result also says which machine it comes from (``host``: CPU model, cores, Python, and the
time of a fixed pure-Python calibration loop), printed under every table, so that figures from
two machines, or from one machine under two loads, can be told apart. ``bench_markdown``
renders a result as the generated page ``docs/benchmarks.md`` (``swarm bench-report``), with
the same tables as ``print_bench``.

``swarm bench --quick`` is a short bench (seconds of the fast path alone, one small scale run,
no whole runs); each of its parts has an option of its own.

Modules: ``host`` (the machine), ``measure`` (the runs), ``usage`` (a command's process tree's
CPU time and context switches), ``profile`` (the rti step profiled), ``report`` (tables and the
page).
"""

from swarm.bench.host import (
    CALIBRATION_ITERATIONS,
    CALIBRATION_REPEATS,
    CALIBRATION_RESULT,
    calibration_ms,
    calibration_work,
    cpu_model,
    host_info,
    host_line,
)
from swarm.bench.measure import (
    DEFAULT_MISSION,
    DEFAULT_SCALE,
    FAST_PATH_RUNS,
    OWN_PROCESS_SOLVERS,
    PEER_SOLVER,
    SOLVERS,
    bench,
    chain_mission,
    compare_solvers,
    default_solvers,
    excerpt,
    interleaved_paper_runs,
    own_process_main,
    own_process_path,
    paper_run,
    path_figures,
    run_against_simulate,
    scale_run,
    simulation_figures,
    tick_log_times,
)
from swarm.bench.profile import FIRST_STEPS, TAIL_CLASSES, profile_figures, profile_rti, tail_breakdown
from swarm.bench.report import (
    BENCH_REPORT_COMMAND,
    BENCHMARKS_PAGE,
    FigureTable,
    bench_markdown,
    bench_tables,
    print_bench,
)

__all__ = [
    "BENCHMARKS_PAGE",
    "BENCH_REPORT_COMMAND",
    "CALIBRATION_ITERATIONS",
    "CALIBRATION_REPEATS",
    "CALIBRATION_RESULT",
    "DEFAULT_MISSION",
    "DEFAULT_SCALE",
    "FAST_PATH_RUNS",
    "FIRST_STEPS",
    "FigureTable",
    "OWN_PROCESS_SOLVERS",
    "PEER_SOLVER",
    "SOLVERS",
    "TAIL_CLASSES",
    "bench",
    "bench_markdown",
    "bench_tables",
    "calibration_ms",
    "calibration_work",
    "chain_mission",
    "compare_solvers",
    "cpu_model",
    "default_solvers",
    "excerpt",
    "host_info",
    "host_line",
    "interleaved_paper_runs",
    "own_process_main",
    "own_process_path",
    "paper_run",
    "path_figures",
    "print_bench",
    "profile_figures",
    "profile_rti",
    "run_against_simulate",
    "scale_run",
    "simulation_figures",
    "tail_breakdown",
    "tick_log_times",
]
