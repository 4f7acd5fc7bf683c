"""``swarm bench``'s whole-run measurement: a real ``swarm run`` in a fresh interpreter, and its
phases read back from the run.mcap it wrote. No timing is asserted: only that the phases are the
run's own, add up to its wall time and come from every tick it sent."""

from __future__ import annotations

from pathlib import Path

from swarm.bench import DEFAULT_MISSION, excerpt, paper_run, tick_log_times
from swarm.mission import dump_mission, load_mission


def test_paper_run_times_a_whole_swarm_run_and_splits_it_at_its_first_and_stop_ticks(
    tmp_path: Path,
) -> None:
    mission = excerpt(load_mission(DEFAULT_MISSION), duration_s=1.0, n_agents=2)
    mission_path = tmp_path / "short.yaml"
    dump_mission(mission, mission_path)

    run = paper_run(mission_path, tmp_path / "run", solver="rti")

    assert run["exit_code"] == 0, Path(run["log"]).read_text()
    assert run["cache"] == "warm" and run["solver"] == "rti"
    assert "--set controller.solver=rti" in run["command"]
    ticks = tick_log_times(tmp_path / "run" / "run.mcap")
    assert run["ticks"] == len(ticks) == mission.n_steps + 1  # every step's tick and the stop tick
    assert ticks == sorted(ticks)
    assert run["loop_s"] == (ticks[-1] - ticks[0]) / 1e9
    assert min(run["start_s"], run["loop_s"], run["end_s"]) > 0
    assert abs(run["start_s"] + run["loop_s"] + run["end_s"] - run["wall_s"]) < 1e-6
    assert (tmp_path / "run" / "summary.json").exists()


def test_paper_run_reports_a_failed_command_without_phases(tmp_path: Path) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("version: 1\nname: broken\n")

    run = paper_run(broken, tmp_path / "run", solver="rti")

    assert run["exit_code"] == 2
    assert run["ticks"] == 0
    assert run["start_s"] is run["loop_s"] is run["end_s"] is None
    assert "error" in Path(run["log"]).read_text()
