"""Faults in mission files (swarm.mission): the fault syntax and its errors, named; the shipped
fault files extend the paper mission; ``extends`` merges and refuses cycles. The runs of a swarm
under faults are in tests/runtime/test_faults.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from swarm.mission import Mission, MissionError, load_mission
from tests.support.repo import MISSION_FILES, PAPER


@pytest.mark.parametrize(
    "text",
    [
        "kill:auv2@40",
        "freeze:auv2@20+3",
        "link-down:auv1-auv2@60+15",
        "solver-fail:auv3@30+2",
        "drop-coordinator@50",
    ],
)
def test_fault_syntax_round_trips(text: str) -> None:
    mission = load_mission(PAPER, faults=[text])
    assert [f.label() for f in mission.faults] == [text]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("kill@3", "needs agent"),
        ("kill:auv9@3", "not in the team"),
        ("link-down:auv1@3+1", "written A-B"),
        ("link-down:auv1-auv1@3+1", "two different agents"),
        ("solver-fail:auv2@3", "needs duration_s"),
        ("drop-coordinator:auv1@3", "takes no agent"),
        ("explode:auv1@2", "expected one of"),
        ("kill:auv2@soon", "must be numbers"),
        ("kill:auv2@500", "not within"),
        ("freeze:auv2@3+-1", "greater than 0"),
    ],
)
def test_bad_faults_are_rejected_by_name(text: str, message: str) -> None:
    with pytest.raises(MissionError, match=message) as info:
        load_mission(PAPER, faults=[text])
    assert str(PAPER) in str(info.value)


def test_fault_files_extend_the_paper_mission(paper_mission: Mission) -> None:
    paper = paper_mission
    for path in sorted((MISSION_FILES / "faults").glob("*.yaml")):
        mission = load_mission(path)
        assert mission.faults, path
        assert mission.team == paper.team and mission.obstacles == paper.obstacles
        assert mission.controller.solver == "rti"


def test_extends_merges_and_refuses_cycles(tmp_path: Path, paper_mission: Mission) -> None:
    child = tmp_path / "child.yaml"
    child.write_text(
        yaml.safe_dump({"extends": str(PAPER.resolve()), "name": "child", "controller": {"horizon": 15}})
    )
    mission = load_mission(child)
    assert mission.name == "child" and mission.controller.horizon == 15
    assert mission.controller.weights == paper_mission.controller.weights  # merged, not replaced
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("extends: b.yaml\n")
    b.write_text("extends: a.yaml\n")
    with pytest.raises(MissionError, match="extends itself"):
        load_mission(a)
