"""``swarm bench``'s whole-run measurement: a real ``swarm run`` in a fresh interpreter, and its
phases read back from the run.mcap it wrote. No timing is asserted: only that the phases are the
run's own, add up to its wall time and come from every tick it sent."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.compiled.codegen import LIBRARY_SUFFIX, cache_dir
from swarm.bench import DEFAULT_MISSION, bench, excerpt, paper_run, tick_log_times
from swarm.mission import dump_mission, load_mission
from swarm.results import STRING_COLUMNS, read_csv_columns


def test_paper_run_times_a_whole_swarm_run_and_splits_it_at_its_first_and_stop_ticks(
    tmp_path: Path,
) -> None:
    mission = excerpt(load_mission(DEFAULT_MISSION), duration_s=1.0, n_agents=2)
    mission_path = tmp_path / "short.yaml"
    dump_mission(mission, mission_path)

    held = "warm" if any(cache_dir().glob(f"*{LIBRARY_SUFFIX}")) else "empty"  # CI starts with an empty one

    run = paper_run(mission_path, tmp_path / "run", solver="rti")

    assert run["exit_code"] == 0, Path(run["log"]).read_text()
    assert run["cache"] == held and run["cache_dir"] == str(cache_dir())
    assert run["solver"] == "rti"
    assert run["command"] == f"swarm run {mission_path} --set controller.solver=rti"
    ticks = tick_log_times(tmp_path / "run" / "run.mcap")
    assert run["ticks"] == len(ticks) == mission.n_steps + 1  # every step's tick and the stop tick
    assert ticks == sorted(ticks)
    assert run["loop_s"] == (ticks[-1] - ticks[0]) / 1e9
    assert min(run["start_s"], run["loop_s"], run["end_s"]) > 0
    assert abs(run["start_s"] + run["loop_s"] + run["end_s"] - run["wall_s"]) < 1e-6
    assert (tmp_path / "run" / "summary.json").exists()
    # The figures, collected from the plot workers while the recorder finished run.mcap, and
    # reported.
    from swarm.results.plots import FIGURES

    assert sorted(path.name for path in (tmp_path / "run").glob("*.png")) == sorted(FIGURES)
    log = "".join(Path(run["log"]).read_text().split())  # rich wraps long lines in a log
    assert all(f"plot:{tmp_path / 'run' / name}" in log for name in FIGURES), log[-2000:]

    # The same run again takes both vehicles' converged first solves from the solver cache, and
    # flies the same way to the bit (the solve times aside).
    again = paper_run(mission_path, tmp_path / "again", solver="rti")
    assert again["exit_code"] == 0 and again["first_solves_cached"] == "2/2"
    for agent_id in ("auv1", "auv2"):
        first, second = (
            read_csv_columns(tmp_path / name / "timeseries" / f"{agent_id}.csv", STRING_COLUMNS)
            for name in ("run", "again")
        )
        for column in set(first) - {"solve_ms"}:
            assert np.array_equal(first[column], second[column], equal_nan=first[column].dtype.kind == "f")


def test_paper_run_reports_a_failed_command_without_phases(tmp_path: Path) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("version: 1\nname: broken\n")

    run = paper_run(broken, tmp_path / "run", solver="rti")

    assert run["exit_code"] == 2
    assert run["ticks"] == 0
    assert run["start_s"] is run["loop_s"] is run["end_s"] is None
    assert "error" in Path(run["log"]).read_text()


def test_bench_tables_keep_their_units() -> None:
    """The units' brackets ("[ms]") are not taken for rich markup and dropped."""
    from rich.console import Console

    from swarm.bench import print_bench

    figures = {
        "step_ms": {"median": 3.0, "p95": 4.0, "p99": 5.0, "max": 6.0},
        "initial_solve_ms": 600.0,
        "steps": 900,
        "failures": 1,
        "steps_without_command": 0,
        "rms_tracking_error_m": 1.19,
        "min_obstacle_clearance_m": 0.019,
        "min_inter_agent_distance_m": 2.9,
        "wall_s": 4.3,
    }
    run = {"command": "swarm run m.yaml", "cache": "warm", "wall_s": 21.5, "exit_code": 0}
    run |= {"start_s": 3.5, "loop_s": 16.7, "end_s": 1.3}
    scale = {"n": 3, "simulated_s": 9.9, "loop_wall_s": 1.4, "real_time_factor": 7.1}
    scale |= {"run_wall_s": 3.6, "failures": 0}
    result = {"mission": "m", "duration_s": 45.0, "paths": {"rti": figures}, "paper_runs": [run]}
    result["scale"] = [scale]
    console = Console(record=True, width=200)

    print_bench(result, console)

    text = console.export_text()
    for label in ("step median [ms]", "RMS tracking error [m]", "start-up [s]", "mission loop [s]"):
        assert label in text


@pytest.mark.parametrize("command", ["validate", "report"])
def test_cli_errors_print_brackets_as_they_are(tmp_path: Path, command: str) -> None:
    """Both kinds of error line: an exception's text (validate) and a message of the CLI's own
    with a path in it (report)."""
    from typer.testing import CliRunner

    from swarm.cli import app

    missing = tmp_path / "[ms]missing"
    result = CliRunner().invoke(app, [command, str(missing)])

    assert result.exit_code == 2
    assert "[ms]missing" in result.output.replace("\n", "")


@pytest.mark.acceptance
def test_cold_paper_run_compiles_into_a_new_empty_cache_each_time(tmp_path: Path) -> None:
    """Twice into the same --out: each cold run gets a folder of its own, empty before it, so the
    second is not run on the first one's compiled solver (about a minute: two compilations)."""
    mission = excerpt(load_mission(DEFAULT_MISSION), duration_s=1.0, n_agents=2)
    mission_path = tmp_path / "short.yaml"
    dump_mission(mission, mission_path)
    caches = []
    for _ in range(2):
        result = bench(
            mission_path, 1.0, ("rti",), scale=(), out_dir=tmp_path / "out", paper_runs=0, cold_paper_run=True
        )
        (run,) = result["paper_runs"]
        log = (tmp_path / "out" / "paper1.log").read_text(errors="replace")
        assert run["exit_code"] == 0, log[-3000:]
        assert run["cache"] == "empty" and run["first_solves_cached"] == "0/2"
        assert run["ticks"] == mission.n_steps + 1
        caches.append({path for path in (tmp_path / "out").glob("empty-cache-*")})
    (first,) = caches[0]
    (second,) = caches[1] - caches[0]
    assert any(first.glob(f"*{LIBRARY_SUFFIX}")) and any(second.glob(f"*{LIBRARY_SUFFIX}"))  # each its own


def test_the_benchmarks_page_shows_the_host_and_the_figures_of_a_real_bench(tmp_path: Path) -> None:
    """The cheapest real bench (the fast path alone, one second of the leader and its follower, no
    whole runs, no scale runs) through the command line: its JSON has the host beside every other
    key, and the page written from it (``--markdown``, and ``swarm bench-report`` from the JSON)
    says it is generated and shows the host line next to the figures."""
    import json
    import platform
    import re

    from typer.testing import CliRunner

    from swarm.bench import BENCH_REPORT_COMMAND, bench_markdown, host_line
    from swarm.cli import app

    page_path = tmp_path / "benchmarks.md"
    options = ["--mission", str(DEFAULT_MISSION), "--duration", "1", "--solver", "rti", "--scale", ""]
    options += ["--paper-runs", "0", "--out", str(tmp_path / "runs"), "--json", "--markdown", str(page_path)]
    options += ["--no-profile"]
    runner = CliRunner()
    done = runner.invoke(app, ["bench", *options])

    assert done.exit_code == 0, done.output
    # In this process CasADi hands what its solvers print (qpOASES' banner) to sys.stdout, which
    # the runner captures ahead of the JSON; a `swarm bench --json` process prints the JSON alone.
    printed_json = done.stdout[re.search(r"^\{$", done.stdout, re.MULTILINE).start() :]
    result = json.loads(printed_json)
    assert set(result) == {
        *("host", "mission", "duration_s", "blasfeo", "blasfeo_overrides", "paths", "paper_runs", "scale"),
        *("paper_simulate_runs", "paper_run_vs_simulate"),  # no pairs: none measured, no ratio
        "part_hosts",
    }
    assert result["part_hosts"] == {"solvers": result["host"]}  # no other part was run
    assert result["paper_runs"] == result["paper_simulate_runs"] == []
    assert result["paper_run_vs_simulate"]["ratio"] is None
    host = result["host"]
    assert host["cpu"] and host["cores"] >= 1 and host["calibration_ms"] > 0
    assert host["python"] == f"{platform.python_implementation()} {platform.python_version()}"
    assert host_line(host) in " ".join(done.stderr.split())  # printed with the tables

    page = page_path.read_text(encoding="utf-8")
    assert page == bench_markdown(result)
    assert result["blasfeo_overrides"] == ["blasfeo_dvecnrm_inf"]  # compiled here: this host has a C compiler
    assert "- BLASFEO functions run from the project's own C: blasfeo_dvecnrm_inf" in page.splitlines()
    assert BENCH_REPORT_COMMAND in page.splitlines()[0]  # says at its top that it is generated, and how
    lines = page.splitlines()
    host_at = lines.index(f"**{host_line(host)}**")
    rti = result["paths"]["rti"]
    median_at = lines.index(f"| step median [ms] | {rti['step_ms']['median']:.2f} |")
    assert host_at < median_at  # the host line, then the figures
    # ... and again under every table, before the next one starts.
    sections = [i for i, line in enumerate(lines) if line.startswith("## ")] + [len(lines)]
    assert len(sections) >= 2
    for start, end in zip(sections, sections[1:], strict=False):
        assert f"- {host_line(host)}" in lines[start:end], lines[start:end]
    p99_over_median = rti["step_ms"]["p99"] / rti["step_ms"]["median"]
    assert rti["p99_over_median"] == pytest.approx(p99_over_median) and p99_over_median >= 1
    assert f"| step p99 / median | {p99_over_median:.2f} |" in lines
    assert f"| steps | {rti['steps']} |" in lines and rti["steps"] == 2 * 10

    bench_json = tmp_path / "bench.json"
    bench_json.write_text(printed_json, encoding="utf-8")
    report = runner.invoke(app, ["bench-report", str(bench_json), "--out", str(tmp_path / "again.md")])
    assert report.exit_code == 0, report.output
    assert (tmp_path / "again.md").read_text(encoding="utf-8") == page
    printed = runner.invoke(app, ["bench-report", str(bench_json)])
    assert printed.exit_code == 0 and printed.stdout == page
    missing = runner.invoke(app, ["bench-report", str(tmp_path / "missing.json")])
    assert missing.exit_code == 2 and "cannot read" in " ".join(missing.output.split())
    (tmp_path / "other.json").write_text('{"paths": 1}', encoding="utf-8")
    other = runner.invoke(app, ["bench-report", str(tmp_path / "other.json")])
    assert other.exit_code == 2 and "not the JSON of swarm bench --json" in " ".join(other.output.split())


def test_the_rti_profile_times_the_compiled_calls_inside_every_step_of_a_real_run(tmp_path: Path) -> None:
    """Two seconds of the leader and its follower on the rti path, profiled: every step of both
    vehicles is recorded, each step's compiled calls are part of it (so the Python share lies
    strictly between 0 and 1), the profiled step encloses what the controller's own clock
    measures, and the classes' wrappers are gone afterwards."""
    from agents.compiled.inplace import InPlaceCall
    from agents.control.hpipm import OcpQpSolver
    from agents.control.rti import RtiController
    from agents.control.safety_filter import SafetyFilter
    from swarm.bench import path_figures, profile_rti

    before = (InPlaceCall.__call__, OcpQpSolver.solve, RtiController.make_step, SafetyFilter.filter)
    mission = excerpt(load_mission(DEFAULT_MISSION), duration_s=2.0, n_agents=2)

    profile = profile_rti(mission, tmp_path / "profile")

    assert (InPlaceCall.__call__, OcpQpSolver.solve, RtiController.make_step, SafetyFilter.filter) == before
    assert profile["steps"] == 2 * mission.n_steps
    assert 0.0 < profile["python_share"] < 1.0
    assert profile["compiled_ms_median"] > 0 and profile["python_ms_median"] > 0
    assert profile["qps_per_step"]["usual"] >= 1 and profile["qp_iterations_median"] >= 1
    step = profile["step_ms"]
    assert 0 < step["median"] <= step["p99"] <= step["max"]
    assert profile["p99_over_median"] == pytest.approx(step["p99"] / step["median"])
    # The profiled step is the controller's step and the filter: never shorter than solve_ms.
    assert step["median"] >= path_figures(tmp_path / "profile")["step_ms"]["median"]
    tail = profile["tail"]
    assert tail["threshold_ms"] == pytest.approx(step["p99"])
    assert tail["steps"] == sum(tail["by_class"].values()) >= 1


def test_the_tail_is_classed_by_the_first_cause_that_fits() -> None:
    """Each step above the p99 goes to one class, tried in the documented order; steps below it
    are not counted."""
    from swarm.bench.profile import FIRST_STEPS, TAIL_CLASSES, _StepRecord, tail_breakdown

    usual = [
        _StepRecord(0, FIRST_STEPS + i, total_s=0.001 + i * 1e-7, qps=1, qp_iterations=8) for i in range(594)
    ]
    slow = 0.010
    tail = [
        _StepRecord(1, 0, total_s=slow, qps=3, reset=True),  # first steps beat everything else
        _StepRecord(1, 10, total_s=slow, qps=3, reset=True, gc_s=0.001),  # reset beats on change
        _StepRecord(1, 11, total_s=slow, qps=3, gc_s=0.001),  # on change beats GC
        _StepRecord(1, 12, total_s=slow, qps=1, gc_s=0.001, qp_iterations=20),  # GC beats iterations
        _StepRecord(1, 13, total_s=slow, qps=1, qp_iterations=20),
        _StepRecord(1, 14, total_s=slow, qps=1, qp_iterations=8),
    ]

    breakdown = tail_breakdown(usual + tail, median_iterations=8, usual_qps=1)

    assert breakdown["steps"] == len(tail)
    assert breakdown["by_class"] == dict.fromkeys(TAIL_CLASSES, 1)
    assert breakdown["median_ms_by_class"]["other"] == pytest.approx(slow * 1e3)


def test_simulate_and_run_of_the_mission_in_interleaved_pairs(tmp_path: Path) -> None:
    """Two pairs of whole commands of a one-second mission, the order swapped in the second: both
    kinds complete, and the ratio is the run's median wall time over the simulation's."""
    from swarm.bench import interleaved_paper_runs, run_against_simulate

    mission = excerpt(load_mission(DEFAULT_MISSION), duration_s=1.0, n_agents=2)
    mission_path = tmp_path / "short.yaml"
    dump_mission(mission, mission_path)

    runs, simulations = interleaved_paper_runs(mission_path, tmp_path, "rti", pairs=2)

    assert [r["subcommand"] for r in runs] == ["run", "run"]
    assert [s["subcommand"] for s in simulations] == ["simulate", "simulate"]
    for figures in runs + simulations:
        assert figures["exit_code"] == 0, Path(figures["log"]).read_text()
        assert figures["wall_s"] > 0
    assert simulations[0]["command"] == f"swarm simulate {mission_path} --set controller.solver=rti"
    assert runs[0]["ticks"] == mission.n_steps + 1 and simulations[0]["ticks"] == 0  # no recorder
    # The order swapped: the first pair's simulation ended before its run, the second's after.
    logs = [Path(f["log"]).stat().st_mtime for f in (simulations[0], runs[0], runs[1], simulations[1])]
    assert logs == sorted(logs)
    versus = run_against_simulate(runs, simulations)
    assert versus["pairs"] == 2
    assert versus["ratio"] == pytest.approx(
        np.median([r["wall_s"] for r in runs]) / np.median([s["wall_s"] for s in simulations])
    )
    # The mission loops alone: the run's from its ticks, the simulation's from its summary.
    for figures in runs + simulations:
        assert 0 < figures["loop_s"] < figures["wall_s"]
    assert simulations[0]["loop_s"] == json.loads(
        (tmp_path / "paper-simulate1" / "summary.json").read_text()
    )["wall_s"]
    assert versus["loop_ratio"] == pytest.approx(
        np.median([r["loop_s"] for r in runs]) / np.median([s["loop_s"] for s in simulations])
    )
    # What all the processes used: a run is several processes, a simulation one.
    for figures in runs + simulations:
        assert figures["cpu_s"] > 0 and figures["voluntary_switches"] > 0
    assert min(r["processes"] for r in runs) > 5 and {s["processes"] for s in simulations} == {1}
    assert versus["cpu_ratio"] == pytest.approx(
        np.median([r["cpu_s"] for r in runs]) / np.median([s["cpu_s"] for s in simulations])
    )
    assert versus["run_voluntary_switches"] == int(np.median([r["voluntary_switches"] for r in runs]))
    failed = [{**runs[0], "exit_code": 1}, runs[1]]
    assert run_against_simulate(failed, simulations)["pairs"] == 1  # a failed command's pair is left out


def test_the_scale_runs_go_to_fifty_vehicles_by_default() -> None:
    import inspect

    from swarm.bench import DEFAULT_SCALE

    assert inspect.signature(bench).parameters["scale"].default == DEFAULT_SCALE
    assert DEFAULT_SCALE == (3, 5, 10, 20, 50)


def test_a_scale_run_names_the_vehicles_short_of_their_steps(tmp_path: Path) -> None:
    """A real two-vehicle lockstep run flies every step (none named); a row with a vehicle short
    of its steps is shown without a real-time factor, and the vehicle is named under the table,
    with the host of the scale part (taken anew) beside it."""
    from swarm.bench import bench_tables, host_info, host_line, scale_run

    row = scale_run(2, 1.0, tmp_path / "scale2")

    assert row["complete"] and row["incomplete_vehicles"] == {} and row["real_time_factor"] > 0
    short = {**row, "n": 50, "complete": False, "real_time_factor": None, "loop_wall_s": float("nan")}
    short |= {"failures": None, "incomplete_vehicles": {"auv7": 26}}
    scale_host = host_info() | {"calibration_ms": 123.4}
    result = {"mission": "m", "duration_s": 1.0, "paths": {}, "scale": [row, short]}
    result |= {"host": host_info(), "part_hosts": {"scale": scale_host}}

    (table,) = [t for t in bench_tables(result) if t.title.startswith("scale")]

    assert table.rows[1][1:] == [
        f"{short['simulated_s']:.1f}",
        "—",
        "incomplete",
        f"{short['run_wall_s']:.1f}",
        "—",
    ]
    notes = [note for note, _ in table.notes]
    assert "n = 50: vehicles short of their steps (steps flown): auv7 26" in notes
    assert notes[-1] == host_line(scale_host) != host_line(result["host"])


def test_quick_bench_through_the_command_line(tmp_path: Path) -> None:
    """``swarm bench --quick``: five seconds of the fast path alone, profiled, and one small
    scale run; an option given still applies (``--scale-duration``)."""
    import json
    import re

    from typer.testing import CliRunner

    from swarm.cli import app

    options = ["--mission", str(DEFAULT_MISSION), "--quick", "--scale-duration", "2", "--json"]
    done = CliRunner().invoke(app, ["bench", *options, "--out", str(tmp_path / "runs")])

    assert done.exit_code == 0, done.output
    result = json.loads(done.stdout[re.search(r"^\{$", done.stdout, re.MULTILINE).start() :])
    assert list(result["paths"]) == ["rti"] and result["duration_s"] == 5.0
    assert result["paper_runs"] == [] and "ratio_median" not in result
    assert result["rti_profile"]["steps"] == result["paths"]["rti"]["steps"] == 2 * 50
    (scale,) = result["scale"]
    assert scale["n"] == 3 and scale["complete"] and scale["simulated_s"] == pytest.approx(1.9)
    assert set(result["part_hosts"]) == {"solvers", "rti_profile", "scale"}


@pytest.mark.acceptance
def test_a_chain_of_50_completes_its_lockstep_scale_run(tmp_path: Path) -> None:
    """The bench's scale run at n = 50 (10 s of mission, lockstep ``swarm run``), which once hung
    at auv7's step 26: its delivery (67 kB) was over what a receiver reads, and the emulator's
    2450 link counters were lost the same way; both now go in parts (``swarm.wire.parts``). About
    50 s on two cores."""
    from swarm.bench.measure import scale_run

    result = scale_run(50, 10.0, tmp_path / "scale50")
    assert result["complete"], result["incomplete_vehicles"]
    assert result["real_time_factor"] is not None and result["real_time_factor"] > 0
    assert result["failures"] == 0 and set(result["exit_codes"].values()) == {0}


def test_bench_json_keeps_standard_output_for_the_json_alone() -> None:
    """What native code in the bench's process writes to file descriptor 1 (Zenoh's log, through
    Rust's ``tracing``) goes to standard error once ``--json`` holds standard output."""
    import subprocess
    import sys

    script = (
        "import os\n"
        "from swarm.cli.results import _stdout_for_data_only\n"
        "data = _stdout_for_data_only()\n"
        "os.write(1, b'native log line\\n')\n"
        "print('python print')\n"
        "data.write('{\"json\": 1}\\n')\n"
        "data.flush()\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout == '{"json": 1}\n'
    assert "native log line" in done.stderr and "python print" in done.stderr


def test_the_bench_finds_the_paper_mission_from_any_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without --mission, the paper mission beside the package, wherever the command runs; where
    there is none (a wheel), a clear error that names the option."""
    import re

    from typer.testing import CliRunner

    import swarm.bench
    from swarm.cli import app

    monkeypatch.chdir(tmp_path)  # no mission_files/ here
    options = ["bench", "--quick", "--duration", "1", "--scale", "", "--no-profile", "--json"]
    done = CliRunner().invoke(app, [*options, "--out", str(tmp_path / "runs")])

    assert done.exit_code == 0, done.output
    printed_json = done.stdout[re.search(r"^\{$", done.stdout, re.MULTILINE).start() :]
    result = json.loads(printed_json)
    assert result["mission"] == f"{load_mission(DEFAULT_MISSION).name}-excerpt"  # cut from the paper mission
    assert result["paths"]["rti"]["steps"] > 0

    monkeypatch.setattr(swarm.bench, "DEFAULT_MISSION", tmp_path / "missing" / "paper.yaml")
    refused = CliRunner().invoke(app, options)
    assert refused.exit_code == 2
    assert "no paper mission at" in refused.output and "--mission PATH" in refused.output


def test_fast_paths_fly_several_closed_loops_around_the_baseline_and_pool_their_steps(tmp_path: Path) -> None:
    """``compare_solvers`` with two runs of the fast path: one before the baseline, one after,
    the step figures of both runs' steps together, the closed-loop figures the same in both."""
    from swarm.bench import compare_solvers, path_figures
    from swarm.bench.measure import _percentiles, _step_times

    mission = excerpt(load_mission(DEFAULT_MISSION), duration_s=1.0, n_agents=2)
    order: list[str] = []

    def progress(label: str, _step: int, _total: int) -> None:
        if label not in order:
            order.append(label)

    result = compare_solvers(mission, tmp_path, ("baseline", "rti"), progress, fast_path_runs=2)

    assert order == ["rti 1/2", "baseline", "rti 2/2"]
    rti, baseline = result["paths"]["rti"], result["paths"]["baseline"]
    first, second = tmp_path / "rti", tmp_path / "rti-run2"
    pooled = np.concatenate([_step_times(first), _step_times(second)])
    assert rti["step_ms"] == _percentiles(pooled) and rti["runs"] == 2
    assert rti["step_ms_median_by_run"] == [float(np.median(_step_times(run))) for run in (first, second)]
    assert rti["steps"] == 2 * 10 == baseline["steps"]  # one closed loop's steps
    again = path_figures(second)
    for figure in ("rms_tracking_error_m", "min_obstacle_clearance_m", "min_inter_agent_distance_m"):
        assert again[figure] == rti[figure]  # the same closed loop
    assert "runs" not in baseline and not (tmp_path / "baseline-run2").exists()
    assert result["ratio_median"] == baseline["step_ms"]["median"] / rti["step_ms"]["median"]
    with pytest.raises(ValueError, match="at least 1"):
        compare_solvers(mission, tmp_path / "none", ("rti",), fast_path_runs=0)
