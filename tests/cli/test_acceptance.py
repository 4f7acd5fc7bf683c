"""Acceptance: the shipped missions end to end, through the real command line (minutes each).

Marked ``acceptance``: ``make test`` leaves them out, ``make acceptance`` (and CI) runs them.
The figures asserted are the issues' "what it must show".
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.support.repo import REPO_ROOT, SWARM_CLI
from tests.support.runs import check_recording, check_replay

pytestmark = pytest.mark.acceptance

TIMEOUT_S = 40 * 60


def swarm(*args: str) -> subprocess.Popen:
    """``swarm ARGS --no-plots`` from the repository's top folder (the paths are relative to it)."""
    return subprocess.Popen(
        [*SWARM_CLI, *args, "--no-plots"], cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )


def finish(proc: subprocess.Popen) -> str:
    output, _ = proc.communicate(timeout=TIMEOUT_S)
    text = output.decode(errors="replace")
    assert proc.returncode == 0, text[-3000:]
    return text


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """``swarm simulate`` of both paper missions, side by side (one core each)."""
    out = tmp_path_factory.mktemp("simulate")
    procs = {
        name: swarm("simulate", f"mission_files/{name}.yaml", "--out", str(out / name))
        for name in ("paper", "paper_current")
    }
    for proc in procs.values():
        finish(proc)
    return {name: json.loads((out / name / "summary.json").read_text()) for name in procs}


def check_safety(summary: dict) -> None:
    team = summary["team"]
    assert team["min_obstacle_clearance_m"] >= 0.0
    assert team["min_inter_agent_distance_m"] >= 2 * team["r_rb_m"]
    assert team["connectivity_fraction"] == 1.0


@pytest.mark.parametrize("name", ["paper", "paper_current"])
def test_simulate_paper_missions(simulated: dict[str, dict], name: str) -> None:
    summary = simulated[name]
    check_safety(summary)
    for agent in summary["agents"].values():
        limit = 0.25 if agent["role"] == "leader" else 0.5
        assert agent["steady_rms_tracking_error_m"] <= limit, agent
        # A failed solve falls back to the shifted previous plan: every step has a command.
        assert agent["solver"]["solves"] == summary["team"]["steps"]
        assert agent["solver"]["deadline_misses"] == 0


def test_run_paper_mission_as_processes(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    finish(swarm("run", "mission_files/paper.yaml", "--out", str(run_dir)))
    summary = json.loads((run_dir / "summary.json").read_text())
    check_safety(summary)
    pids = summary["processes"]
    assert len(set(pids.values())) == len(pids) >= 5
    assert {"coordinator", "link_emulator", "auv1", "auv2", "auv3"} <= set(pids)
    delivered = {k: v for k, v in summary["links"].items() if v["delivered"]}
    assert delivered
    for link in delivered.values():
        assert link["mean_delay_s"] >= link["mean_distance_m"] / 1500.0 - 1e-12
    # The recording of the whole mission, and the summary given back from it alone.
    check_recording(run_dir)
    check_replay(run_dir, tmp_path / "replay")


def test_sitl_line_runs_in_real_time(tmp_path: Path) -> None:
    finish(swarm("run", "mission_files/sitl_line.yaml", "--out", str(tmp_path), "--realtime"))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["mode"] == "realtime"
    assert summary["team"]["steps"] == 1400
    # Every step is recorded: solved, or missed while the computer was busy (the last input held).
    for agent in summary["agents"].values():
        assert agent["solver"]["solves"] + agent["solver"]["deadline_misses"] == 1400
        assert agent["solver"]["solves"] > 0
    assert summary["team"]["min_inter_agent_distance_m"] >= 2 * summary["team"]["r_rb_m"]


FAULT_EVIDENCE = {
    "agent2_killed": lambda seen: seen["coordinator_lost_at_s"] is not None and seen["launcher"],
    "agent2_frozen": lambda seen: [e["event"] for e in seen["launcher"]] == ["injected", "continued"],
    "link_outage": lambda seen: all(count and count > 0 for count in seen.values()),
    "coordinator_loss": lambda seen: seen["commands_stopped_at_s"] == 50.0,
    "solver_failure": lambda seen: seen["steps_failed"] == 20,
}


@pytest.mark.parametrize("name", sorted(FAULT_EVIDENCE))
def test_fault_scenarios_run_without_crash_or_collision(tmp_path: Path, name: str) -> None:
    """Every scenario of mission_files/faults/ (issue 6): no crash, no collision, and the summary
    says which faults were seen and which reconfigurations were made."""
    run_dir = tmp_path / name
    finish(swarm("run", f"mission_files/faults/{name}.yaml", "--out", str(run_dir), "--no-record"))
    summary = json.loads((run_dir / "summary.json").read_text())
    team = summary["team"]
    assert team["min_obstacle_clearance_m"] >= 0.0
    assert team["min_inter_agent_distance_m"] >= 2 * team["r_rb_m"]
    assert summary["faults"] and all(FAULT_EVIDENCE[name](fault["seen"]) for fault in summary["faults"])
    killed = {fault["agent"] for fault in summary["faults"] if fault["kind"] == "kill"}
    for agent_id, code in summary["exit_codes"].items():
        assert code == (-9 if agent_id in killed else 0), summary["exit_codes"]
    if name == "agent2_killed":
        assert [(e["agent"], e["from"], e["to"]) for e in summary["reconfigurations"]] == [
            ("auv3", "auv2", "auv1")
        ]
        assert [lost["agent"] for lost in summary["lost_agents"]] == ["auv2"]
    else:
        assert summary["reconfigurations"] == []
