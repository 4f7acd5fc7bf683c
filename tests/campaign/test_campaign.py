"""``swarm campaign`` end to end on local worker processes (real ``swarm simulate`` processes from
the spawner, the real solver), and the criteria on rows: every mission is a row, a mission that
fails a criterion says which, and one that errors is a row with its error."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from swarm.campaign.criteria import CRITERIA_NAMES, Criteria, CriteriaError, load_criteria
from swarm.campaign.generate import generate_mission, write_missions
from swarm.campaign.runner import run_campaign
from swarm.campaign.spec import load_spec
from swarm.campaign.table import LEADING_COLUMNS, read_rows
from swarm.cli import app
from tests.support.repo import REPO_ROOT

SPEC_FILE = REPO_ROOT / "mission_files" / "campaign" / "spec.yaml"
TINY = "duration_s=3"
"""Every mission of these tests flies 3 s (30 control steps)."""


def _missions(folder: Path) -> dict[str, Path]:
    """Three missions from one generated mission: as generated, with a solver failure longer
    than the fallback criterion allows, and with a fault only ``swarm run`` can inject (``swarm
    simulate`` refuses it: exit 2)."""
    folder.mkdir()
    data = generate_mission(load_spec(SPEC_FILE), 0).data
    second = data["team"][1]["id"]
    variants = {
        "plain": {},
        "long-fallback": {
            "faults": [{"kind": "solver-fail", "agent": second, "at_s": 0.5, "duration_s": 1.5}]
        },
        "refused": {"faults": [{"kind": "kill", "agent": second, "at_s": 1.0}]},
    }
    paths = {}
    for name, extra in variants.items():
        paths[name] = folder / f"{name}.yaml"
        paths[name].write_text(yaml.safe_dump({**data, "name": name, **extra}, sort_keys=False))
    return paths


def test_a_small_campaign_on_local_workers(tmp_path: Path) -> None:
    _missions(tmp_path / "missions")
    out = tmp_path / "campaign"
    result = CliRunner().invoke(
        app, ["campaign", str(tmp_path / "missions"), "--out", str(out), "--jobs", "2", "--set", TINY]
    )
    assert result.exit_code == 0, result.output

    with open(out / "table.csv", newline="") as handle:
        table = {row["mission"]: row for row in csv.DictReader(handle)}
    assert set(table) == {"plain", "long-fallback", "refused"}
    columns = list(next(iter(table.values())))
    assert columns[: len(LEADING_COLUMNS)] == list(LEADING_COLUMNS)
    for name in CRITERIA_NAMES:
        assert f"pass.{name}" in columns
    for figure in (
        "team.min_obstacle_clearance_m",
        "team.min_inter_agent_distance_m",
        "team.min_obstacle_clearance_plant_m",
        "team.min_inter_agent_distance_plant_m",
        "team.connectivity_fraction",
        "worst.solver.longest_fallback_streak_s",
        "worst.steady_rms_tracking_error_m",
        "steps_without_command",
        "simulate_wall_s",
    ):
        assert figure in columns, figure

    plain, failing, refused = table["plain"], table["long-fallback"], table["refused"]
    assert plain["error"] == "" and plain["pass"] == "pass", plain
    assert float(plain["wall_s"]) > 0 and int(plain["team.steps"]) == 30
    assert int(plain["steps_without_command"]) == 0
    assert failing["error"] == "" and failing["pass"] == "fail"
    assert failing["pass.fallback_streak"] == "fail"
    assert float(failing["worst.solver.longest_fallback_streak_s"]) == pytest.approx(1.5, abs=0.11)
    assert failing["pass.collision_free_vehicles"] == "pass"
    assert refused["pass"] == "fail" and "exit code 2" in refused["error"] and "swarm run" in refused["error"]

    assert len(read_rows(out)) == 3
    report = (out / "report.md").read_text()
    assert "| passed every criterion | 1 |" in report and "| errored (no result) | 1 |" in report
    assert "| long-fallback | fallback_streak |" in report
    for figure in ("clearance", "inter_vehicle", "connectivity", "steady_rms", "fallback_streak"):
        assert (out / f"{figure}.png").stat().st_size > 5_000
    assert (out / "runs" / "plain" / "summary.json").exists()


def _processes_naming(text: str) -> list[int]:
    """Pids of the processes whose command line holds ``text``."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and text in (entry / "cmdline").read_bytes().decode(errors="replace"):
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def test_an_interrupted_campaign_keeps_the_missions_done_and_stops_the_others(tmp_path: Path) -> None:
    paths = write_missions(load_spec(SPEC_FILE), [0, 2, 3], tmp_path / "missions", str(SPEC_FILE))
    out = tmp_path / "campaign"

    def interrupt(row: dict, done: int, total: int) -> None:
        raise KeyboardInterrupt  # as a Ctrl-C after the first mission

    with pytest.raises(KeyboardInterrupt):
        run_campaign([p for _, p in paths], out, jobs=2, overrides=["duration_s=3"], progress=interrupt)
    rows = read_rows(out)
    assert len(rows) == 1 and rows[0]["error"] == ""
    assert (out / "table.csv").read_text().count("\n") == 2
    assert _processes_naming(str(out)) == [], "a mission under way was left running"


def test_campaign_report_draws_two_campaigns_side_by_side(tmp_path: Path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    for folder, streak in ((first, 0.0), (second, 2.0)):
        folder.mkdir()
        row = {
            "mission": "m",
            "error": "",
            "wall_s": 1.0,
            "controller.solver": folder.name,
            "team.min_obstacle_clearance_plant_m": 0.5,
            "team.min_inter_agent_distance_plant_m": 2.0,
            "team.r_rb_m": 0.5,
            "steps_without_command": 0,
            "worst.solver.longest_fallback_streak_s": streak,
            "followers_in_range_broken": 0,
            "reachable_followers.max_steady_rms_m": 0.2,
            "team.connectivity_fraction": 1.0,
        }
        (folder / "rows.jsonl").write_text(json.dumps(row) + "\n")
        (folder / "table.csv").write_text("mission\nm\n")
    result = CliRunner().invoke(
        app, ["campaign-report", str(first), str(second), "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 0, result.output
    report = (tmp_path / "r" / "report.md").read_text()
    assert "| | a | b |" in report
    assert "| passed every criterion | 1 | 0 |" in report
    assert "| `fallback_streak` | longest fallback streak ≤ 1 s | 1 / 0 / 0 | 0 / 1 / 0 |" in report


def test_the_criteria_judge_each_figure() -> None:
    good = {
        "team.min_obstacle_clearance_plant_m": 0.01,
        "team.min_inter_agent_distance_plant_m": 1.0,
        "team.r_rb_m": 0.5,
        "steps_without_command": 0,
        "worst.solver.longest_fallback_streak_s": 1.0,
        "followers_in_range_broken": 0,
        "reachable_followers.max_steady_rms_m": 0.5,
    }
    criteria = Criteria()
    assert criteria.judge(good)["pass"] == "pass"
    for figure, bad, criterion in (
        ("team.min_obstacle_clearance_plant_m", -0.001, "collision_free_obstacles"),
        ("team.min_inter_agent_distance_plant_m", 0.99, "collision_free_vehicles"),
        ("steps_without_command", 1, "every_step_commanded"),
        ("worst.solver.longest_fallback_streak_s", 1.1, "fallback_streak"),
        ("followers_in_range_broken", 1, "in_range"),
        ("reachable_followers.max_steady_rms_m", 0.51, "followers_converge"),
    ):
        verdicts = criteria.judge({**good, figure: bad})
        assert verdicts["pass"] == "fail" and verdicts[f"pass.{criterion}"] == "fail", figure
        assert [c for c in CRITERIA_NAMES if verdicts[f"pass.{c}"] == "fail"] == [criterion]
    # Nothing to judge (no obstacles, no follower with steady windows) is neither pass nor fail.
    unjudged = criteria.judge(
        {**good, "team.min_obstacle_clearance_plant_m": None, "reachable_followers.max_steady_rms_m": None}
    )
    assert unjudged["pass"] == "pass"
    assert unjudged["pass.collision_free_obstacles"] == unjudged["pass.followers_converge"] == "n/a"
    # A mission that errored fails everything.
    assert set(criteria.judge({"error": "exit code 1"}).values()) == {"fail"}


def test_a_criteria_file_is_validated(tmp_path: Path) -> None:
    path = tmp_path / "criteria.yaml"
    path.write_text("max_steady_rms_m: 0.25\n")
    assert load_criteria(path).max_steady_rms_m == 0.25
    path.write_text("max_steady_rms: 0.25\n")
    with pytest.raises(CriteriaError, match="max_steady_rms: Extra inputs"):
        load_criteria(path)


def test_campaign_refuses_what_it_cannot_run(tmp_path: Path) -> None:
    runner = CliRunner()
    missing = runner.invoke(app, ["campaign", str(SPEC_FILE), "--out", str(tmp_path)])
    assert missing.exit_code == 2 and "--seeds" in missing.output
    bad = runner.invoke(app, ["campaign", str(SPEC_FILE), "--seeds", "5:2", "--out", str(tmp_path)])
    assert bad.exit_code == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    nothing = runner.invoke(app, ["campaign", str(empty), "--out", str(tmp_path / "o")])
    assert nothing.exit_code == 2 and "no mission files" in " ".join(nothing.output.split())
