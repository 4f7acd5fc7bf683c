"""Mission-file validation (swarm.mission.load_mission) and the schedules a mission defines.

- The shipped mission files load, with the paper's team, duration and obstacles.
- A table of invalid files, each a small edit of mission_files/paper.yaml written to a temporary
  directory: each must raise MissionError whose message names the file and the offending field.
- ``swarm validate`` exits with code 2 and a one-paragraph message (no traceback) on a bad file.
- ``Mission.reference_at`` / ``formation_at`` give the values of the paper's reference and
  Table 1, with the segment boundaries as Table 1 writes them (30 < t ≤ 70 and so on).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from swarm.cli import app
from swarm.mission import (
    FormationSegment,
    Mission,
    MissionError,
    formation_along,
    formation_at,
    load_mission,
)
from tests.support.missions import MissionFile, paper_data
from tests.support.repo import PAPER, PAPER_CURRENT


# ---- the shipped files -----------------------------------------------------------------------
@pytest.mark.parametrize("path", [PAPER, PAPER_CURRENT], ids=["paper", "paper_current"])
def test_shipped_missions_load(path: Path) -> None:
    mission = load_mission(path)
    assert mission.version == 1
    assert mission.chain_order() == ["auv1", "auv2", "auv3"]
    assert mission.head == "auv1"
    assert mission.followers_below("auv1") == ["auv2", "auv3"]
    assert mission.followers_below("auv3") == []
    assert mission.duration_s == 110.0
    assert mission.timing.control_dt_s == 0.1
    assert mission.n_steps == 1100
    assert len(mission.obstacles) == 3
    assert [o.radius for o in mission.obstacles] == [1.0, 2.0, 0.5]
    np.testing.assert_allclose(mission.obstacles[2].position_at(10.0), [70 - 3.3, -4, 4])
    assert mission.vehicle("auv3").initial_pose == [0, -7, 1, 0, 0, 0]
    assert mission.vehicle("auv2").leader == "auv1"
    assert len(mission.formation) == 4
    assert mission.communication_range_m == 20.0
    with pytest.raises(KeyError, match="auv9"):
        mission.vehicle("auv9")


def test_current_mission_has_its_current() -> None:
    plain, current = load_mission(PAPER), load_mission(PAPER_CURRENT)
    assert plain.current.velocity_ned == [0.0, 0.0, 0.0]
    assert plain.current.gauss_markov is None
    assert current.current.velocity_ned == [0.24, 0.18, 0.0]
    assert math.hypot(*current.current.velocity_ned) == pytest.approx(0.30)
    assert current.current.gauss_markov is not None
    assert current.current.gauss_markov.std_m_s == 0.05
    assert current.current.gauss_markov.time_constant_s == 30.0


# ---- invalid files ---------------------------------------------------------------------------
Edit = Callable[[dict[str, Any]], Any]


def _set(path: str, value: Any) -> Edit:
    """An edit that sets a dotted path (list indices as integers) of the paper mission."""

    def edit(d: dict[str, Any]) -> dict[str, Any]:
        *parents, last = path.split(".")
        node: Any = d
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
        return d

    return edit


def _delete(path: str) -> Edit:
    def edit(d: dict[str, Any]) -> dict[str, Any]:
        *parents, last = path.split(".")
        node: Any = d
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        del node[last]
        return d

    return edit


def _then(*edits: Edit) -> Edit:
    def edit(d: dict[str, Any]) -> dict[str, Any]:
        for e in edits:
            d = e(d)
        return d

    return edit


def _text(text: str) -> Edit:
    return lambda _d: text


MISSING = object()
"""Marks a case whose file is not written at all."""


INVALID_CASES: list[tuple[str, Edit | object, list[str]]] = [
    ("unknown_top_level_key", _set("obstacle", []), ["obstacle", "Extra inputs are not permitted"]),
    ("unknown_nested_key", _set("controller", {"horizn": 20}), ["controller.horizn", "Extra inputs"]),
    ("unknown_key_in_vehicle", _set("team.1.speed", 1.0), ["team.1.speed"]),
    ("wrong_type", _set("duration_s", "long"), ["duration_s", "valid number"]),
    ("wrong_type_in_list", _set("team.0.initial_pose", [0, 0, "deep", 0, 0, 0]), ["team.0.initial_pose.2"]),
    ("missing_team", _delete("team"), ["team", "Field required"]),
    ("missing_reference", _delete("reference"), ["reference", "Field required"]),
    ("missing_pose", _delete("team.2.initial_pose"), ["team.2.initial_pose", "Field required"]),
    ("short_vector", _set("team.0.initial_pose", [0, 0, 0, 0, 0]), ["team.0.initial_pose", "6"]),
    ("negative_radius", _set("obstacles.1.radius", -2.0), ["obstacles.1.radius", "greater than 0"]),
    ("zero_duration", _set("duration_s", 0), ["duration_s", "greater than 0"]),
    ("bad_agent_id", _set("team.0.id", "AUV 1"), ["team.0.id", "pattern"]),
    (
        "vehicles_too_close",
        _set("team.2.initial_pose", [-3, -3, -2.5, 0, 0, 0]),
        ["team", "auv1 and auv3", "0.50 m apart"],
    ),
    (
        "two_heads",
        _delete("team.2.leader"),
        ["team", "exactly one vehicle must have no leader", "auv1", "auv3"],
    ),
    ("leader_not_in_team", _set("team.2.leader", "auv9"), ["team", "auv3.leader", "auv9", "not in the team"]),
    ("self_leader", _set("team.1.leader", "auv2"), ["team", "auv2 cannot lead itself"]),
    ("duplicate_id", _set("team.2.id", "auv2"), ["team", "duplicate ids", "auv2"]),
    (
        # A tick and a broadcast carry at most 64 ids: a larger team would hang in `swarm run`.
        "team_of_65",
        _set("team", [{"id": f"a{i}", "initial_pose": [3.0 * i, 0, 5, 0, 0, 0]} for i in range(65)]),
        ["team", "at most 64"],
    ),
    (
        "cycle_below_a_head",
        _then(_set("team.1.leader", "auv3"), _set("team.2.leader", "auv2")),
        ["team", "do not form one chain"],
    ),
    (
        "cycle_without_head",
        _then(
            _set(
                "team",
                [
                    {"id": "a", "leader": "b", "initial_pose": [0, 0, 0, 0, 0, 0]},
                    {"id": "b", "leader": "a", "initial_pose": [5, 0, 0, 0, 0, 0]},
                ],
            ),
            _set("formation", []),
        ),
        ["team", "exactly one vehicle must have no leader", "found []"],
    ),
    (
        "two_followers_of_one_leader",
        _set("team.2.leader", "auv1"),
        ["team", "auv1 leads", "auv2", "auv3", "one follower per leader"],
    ),
    (
        "reference_segments_out_of_order",
        _set("reference.1.start_s", 60),
        ["reference", "segment 1 starts at 60.0 s", "before segment 0 ends at 70.0 s"],
    ),
    (
        "formation_segments_out_of_order",
        _set("formation.2.start_s", 50),
        ["formation", "segment 2 starts at 50.0 s"],
    ),
    ("reference_not_from_zero", _set("reference.0.start_s", 5), ["reference", "must start at 0 s"]),
    (
        "end_before_start",
        _set("formation.1.end_s", 20),
        ["formation.1", "end_s (20.0) must be after start_s (30.0)"],
    ),
    (
        "end_equals_start",
        _set("reference.1.end_s", 70),
        ["reference.1", "end_s (70.0) must be after start_s"],
    ),
    (
        "formation_vector_for_head",
        _set("formation.0.vectors.auv1", {"a": [0, 1, 0, 0, 0, 0]}),
        ["formation[0].vectors", "'auv1'", "not a follower"],
    ),
    (
        "formation_vector_for_unknown_agent",
        _set("formation.3.vectors.auv7", {"a": [0, 1, 0, 0, 0, 0]}),
        ["formation[3].vectors", "'auv7'", "not a follower"],
    ),
    (
        "formation_vector_wrong_length",
        _set("formation.0.vectors.auv2.a", [0, 1, 4]),
        ["formation.0.vectors.auv2.a"],
    ),
    (
        "formation_not_from_zero",
        _set("formation.0.start_s", 5),
        ["formation", "no formation vector at t = 0"],
    ),
    (
        "follower_missing_from_first_formation",
        _delete("formation.0.vectors.auv3"),
        ["formation", "['auv3']", "no formation vector at t = 0"],
    ),
    (
        "reserved_id",
        _set("team.2.id", "world"),
        ["team", "reserved"],
    ),
    ("wrong_version", _set("version", 2), ["version", "Input should be 1"]),
    ("missing_version", _delete("version"), ["version", "Field required"]),
    ("nan_value", _set("obstacles.0.radius", float("nan")), ["obstacles.0.radius", "finite number"]),
    (
        "inf_value",
        _set("team.1.initial_pose", [0, math.inf, 0, 0, 0, 0]),
        ["team.1.initial_pose.1", "finite"],
    ),
    (
        "plant_dt_does_not_divide_control_dt",
        _set("timing", {"control_dt_s": 0.1, "plant_dt_s": 0.03}),
        ["timing", "plant_dt_s (0.03) must divide control_dt_s (0.1)"],
    ),
    ("plant_dt_longer_than_control_dt", _set("timing", {"plant_dt_s": 0.2}), ["timing", "plant_dt_s (0.2)"]),
    (
        "plant_dt_far_too_fine",
        _set("timing", {"plant_dt_s": 1e-7}),
        ["timing", "1000000 plant steps a control step", "at most 1000"],
    ),
    (
        "vehicle_starts_inside_an_obstacle",
        _set("obstacles.0.position", [0.5, 0, 0]),
        ["team", "auv2 starts 0.50 m from obstacles[0]'s centre", "radius + r_rb = 1.5 m"],
    ),
    (
        "vehicle_starts_within_r_rb_of_an_obstacle",
        _set("obstacles.0.position", [0, -8.4, 1]),
        ["team", "auv3 starts 1.40 m from obstacles[0]'s centre", "radius + r_rb = 1.5 m"],
    ),
    ("bad_literal", _set("controller", {"solver": "fast"}), ["controller.solver", "baseline"]),
    (
        "boolean_for_a_number",
        _set("duration_s", True),
        ["duration_s", "a number is expected here, got a boolean"],
    ),
    (
        "boolean_in_a_vector",
        _set("team.1.initial_pose", [0, True, 0, 0, 0, 0]),
        ["team.1.initial_pose", "got a boolean"],
    ),
    ("boolean_in_a_section", _set("link", {"loss_at_range": False}), ["link.loss_at_range", "got a boolean"]),
    (
        "source_level_beyond_any_source",
        _set("link", {"preset": "acoustic", "source_level_db": 1e6}),
        ["link.source_level_db", "less than or equal to 250"],
    ),
    (
        "carrier_below_the_link_budget",
        _set("link", {"preset": "acoustic", "frequency_khz": 1e-6}),
        ["link.frequency_khz", "greater than or equal to 0.1"],
    ),
    (
        "horizon_too_short",
        _set("controller", {"horizon": 1}),
        ["controller.horizon", "greater than or equal to 2"],
    ),
    ("not_yaml", _text("version: 1\nteam: [unclosed\n  - : :\n"), ["not valid YAML"]),
    ("yaml_list", _text("- version: 1\n- name: paper\n"), ["must be a YAML mapping", "list"]),
    ("yaml_scalar", _text("just a sentence\n"), ["must be a YAML mapping", "str"]),
    ("empty_file", _text(""), ["must be a YAML mapping", "NoneType"]),
    ("missing_file", MISSING, ["cannot read mission file"]),
]


def write_case(tmp_path: Path, name: str, edit: Edit | object) -> Path:
    path = tmp_path / f"{name}.yaml"
    if edit is MISSING:
        return path
    assert callable(edit)
    content = edit(copy.deepcopy(paper_data()))
    path.write_text(content if isinstance(content, str) else yaml.safe_dump(content, sort_keys=False))
    return path


@pytest.mark.parametrize(("name", "edit", "fragments"), INVALID_CASES, ids=[c[0] for c in INVALID_CASES])
def test_invalid_mission_raises_mission_error(
    tmp_path: Path, name: str, edit: Edit | object, fragments: list[str]
) -> None:
    path = write_case(tmp_path, name, edit)
    with pytest.raises(MissionError) as info:
        load_mission(path)
    message = str(info.value)
    assert str(path) in message, message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in:\n{message}"


def test_unedited_copy_is_valid(tmp_path: Path, paper_mission: Mission) -> None:
    """The table's cases fail because of their edit, not because of how they are written."""
    path = write_case(tmp_path, "copy", lambda d: d)
    assert load_mission(path) == paper_mission


def test_validation_reports_every_problem(tmp_path: Path) -> None:
    path = write_case(tmp_path, "two", _then(_set("duration_s", "long"), _set("obstacles.0.radius", -1)))
    with pytest.raises(MissionError, match=r"2 problem\(s\)") as info:
        load_mission(path)
    assert "duration_s" in str(info.value) and "obstacles.0.radius" in str(info.value)


# ---- the CLI ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "edit", "field"),
    [
        ("cli_nested", _set("controller", {"horizn": 20}), "controller.horizn"),
        ("cli_type", _set("duration_s", "long"), "duration_s"),
        ("cli_chain", _set("team.2.leader", "auv9"), "auv3.leader"),
        ("cli_missing", MISSING, "cannot read mission file"),
        ("cli_inside_obstacle", _set("obstacles.0.position", [-3, -3, -2]), "obstacles[0]"),
        ("cli_plant_dt", _set("timing", {"plant_dt_s": 1e-7}), "plant_dt_s"),
    ],
)
def test_cli_validate_bad_file_exits_2(tmp_path: Path, name: str, edit: Edit | object, field: str) -> None:
    path = write_case(tmp_path, name, edit)
    result = CliRunner().invoke(app, ["validate", str(path)])
    assert result.exit_code == 2, result.output
    output = " ".join(result.output.split())  # rich wraps long lines
    assert output.startswith("error:")
    assert field in output
    assert "Traceback" not in output
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_cli_validate_good_file() -> None:
    result = CliRunner().invoke(app, ["validate", str(PAPER)])
    assert result.exit_code == 0, result.output
    output = " ".join(result.output.split())  # rich wraps long lines
    assert "valid (schema v1)" in output
    assert "chain auv1 → auv2 → auv3" in output
    assert "110.0 s; 3 obstacle(s); d_c = 20.0 m" in output


MISSION_COMMANDS = (
    ["validate", "MISSION"],
    ["simulate", "MISSION"],
    ["run", "MISSION"],
    ["credentials", "MISSION", "--out", "CREDS"],
    ["agent", "--mission", "MISSION", "--id", "auv1"],
    ["coordinator", "--mission", "MISSION"],
    ["link-emulator", "--mission", "MISSION"],
    ["record", "--mission", "MISSION"],
)
"""Every command that loads a mission, with its arguments (MISSION and CREDS filled in)."""


def test_cli_validate_applies_set_overrides() -> None:
    result = CliRunner().invoke(app, ["validate", str(PAPER), "--set", "duration_s=15"])
    assert result.exit_code == 0, result.output
    assert "15.0 s;" in " ".join(result.output.split())


def test_cli_takes_set_overrides_from_swarm_set_when_given_no_set() -> None:
    """``SWARM_SET`` (space-separated KEY=VALUE): how docker compose hands every container the same
    overrides; an explicit ``--set`` wins over it."""
    env = {"SWARM_SET": "duration_s=15 link.preset=modem"}
    result = CliRunner().invoke(app, ["validate", str(PAPER)], env=env)
    assert result.exit_code == 0, result.output
    assert "15.0 s;" in " ".join(result.output.split())
    result = CliRunner().invoke(app, ["validate", str(PAPER), "--set", "duration_s=20"], env=env)
    assert result.exit_code == 0, result.output
    assert "20.0 s;" in " ".join(result.output.split())
    result = CliRunner().invoke(app, ["validate", str(PAPER)], env={"SWARM_SET": "timing.plant_dt_s=1e-7"})
    assert result.exit_code == 2 and "plant_dt_s" in " ".join(result.output.split()), result.output


def test_swarm_set_is_not_handed_on_to_the_processes_of_a_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """`swarm run` applies the overrides itself and hands its processes the mission with them in:
    they must not apply SWARM_SET once more (it would win over `swarm run --set`)."""
    from swarm.cli import SET_ENVIRONMENT_VARIABLE
    from swarm.runtime.spawner import LAUNCHER_ONLY, child_environment

    assert SET_ENVIRONMENT_VARIABLE in LAUNCHER_ONLY
    monkeypatch.setenv(SET_ENVIRONMENT_VARIABLE, "duration_s=15")
    assert SET_ENVIRONMENT_VARIABLE not in child_environment()


@pytest.mark.parametrize("command", MISSION_COMMANDS, ids=lambda c: c[0])
def test_every_mission_command_refuses_a_bad_override_with_exit_2(tmp_path: Path, command: list[str]) -> None:
    """``--set`` works on every command that loads a mission: a setting that makes the mission
    invalid is refused before anything starts, naming the field."""
    args = [str(PAPER) if a == "MISSION" else str(tmp_path / "creds") if a == "CREDS" else a for a in command]
    result = CliRunner().invoke(app, [*args, "--set", "timing.plant_dt_s=1e-7"])
    assert result.exit_code == 2, result.output
    assert "plant_dt_s" in " ".join(result.output.split())
    assert not (tmp_path / "creds").exists()


# ---- schedules -------------------------------------------------------------------------------
def test_reference_at_paper_values(paper_mission: Mission) -> None:
    # 0-70 s: [0.7t − 3, −3, 2, 0, 0, 0], rate [0.7, 0, …].
    pose, rate, index = paper_mission.reference_at(0.0)
    np.testing.assert_allclose(pose, [-3, -3, 2, 0, 0, 0])
    np.testing.assert_allclose(rate, [0.7, 0, 0, 0, 0, 0])
    assert index == 0
    pose, _, index = paper_mission.reference_at(50.0)
    np.testing.assert_allclose(pose, [32.0, -3, 2, 0, 0, 0], atol=1e-12)
    assert index == 0
    pose, _, index = paper_mission.reference_at(70.0)  # the end of a segment still belongs to it
    np.testing.assert_allclose(pose, [46.0, -3, 2, 0, 0, 0], atol=1e-12)
    assert index == 0
    # 70-110 s: [0.5t + 11.3, −3, 0.5t − 32.7, 0, 0, 0].
    pose, rate, index = paper_mission.reference_at(80.0)
    np.testing.assert_allclose(pose, [51.3, -3, 7.3, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rate, [0.5, 0, 0.5, 0, 0, 0])
    assert index == 1
    pose, _, index = paper_mission.reference_at(70.05)
    np.testing.assert_allclose(pose, [46.325, -3, 2.325, 0, 0, 0], atol=1e-12)
    assert index == 1
    # Past the end the final pose is held with zero rate.
    pose, rate, index = paper_mission.reference_at(200.0)
    np.testing.assert_allclose(pose, [66.3, -3, 22.3, 0, 0, 0], atol=1e-12)
    np.testing.assert_array_equal(rate, np.zeros(6))
    assert index == 1


def test_formation_at_table_1(paper_mission: Mission) -> None:
    cases = [
        # (agent, t, A(t), rate, segment)
        ("auv2", 0.0, [0, 1, 4, 0, 0, 0], [0] * 6, 0),
        ("auv3", 10.0, [0, -2, 0, 0, 0, 0], [0] * 6, 0),
        ("auv2", 30.0, [0, 1, 4, 0, 0, 0], [0] * 6, 0),  # 0 ≤ t ≤ 30 still holds at 30
        ("auv2", 30.05, [-5, 0, 0, 0, 0, 0], [0] * 6, 1),  # 30 < t ≤ 70
        ("auv3", 70.0, [-5, 0, 0, 0, 0, 0], [0] * 6, 1),
        ("auv2", 80.0, [-5.1, 0.6, 0, 0, 0, -0.9], [-0.56, 0.07, 0, 0, 0, -0.08], 2),
        ("auv3", 80.0, [0, -1.3, 0, 0, 0, 1.8], [0, -0.14, 0, 0, 0, 0.16], 2),
        ("auv2", 90.0, [-10.7, 1.3, 0, 0, 0, -1.7], [-0.56, 0.07, 0, 0, 0, -0.08], 2),
        ("auv2", 100.0, [-16.3, 2.0, 0, 0, -0.5, 0], [-0.56, 0.07, 0, 0, 0.1, 0], 3),
        ("auv3", 105.0, [0, -4.8, 0, 0, 0.0, 0], [0, -0.14, 0, 0, 0.1, 0], 3),
        # Past the last segment its final value is held, with zero rate.
        ("auv2", 150.0, [-21.9, 2.7, 0, 0, 0.5, 0], [0] * 6, 3),
    ]
    for agent, t, value, rate, segment in cases:
        a, r, index = paper_mission.formation_at(agent, t)
        np.testing.assert_allclose(a, value, atol=1e-9, err_msg=f"{agent} at t = {t}")
        np.testing.assert_allclose(r, rate, atol=1e-12, err_msg=f"{agent} rate at t = {t}")
        assert index == segment, (agent, t)


def test_formation_at_for_the_head_is_zero(paper_mission: Mission) -> None:
    a, r, index = paper_mission.formation_at("auv1", 40.0)
    np.testing.assert_array_equal(a, np.zeros(6))
    np.testing.assert_array_equal(r, np.zeros(6))
    assert index == -1


def test_formation_in_gaps_and_after_an_agents_last_segment(mission_file: MissionFile) -> None:
    """Between two segments (20 → 40 s) the value reached at the end of the earlier one is held,
    with zero rate; an agent that a later segment does not name keeps its last value."""
    d = paper_data()
    d["formation"] = [
        {
            "start_s": 0,
            "end_s": 20,
            "vectors": {
                "auv2": {"a": [1, 0, 0, 0, 0, 0], "b": [0.1, 0, 0, 0, 0, 0]},
                "auv3": {"a": [0, -2, 0, 0, 0, 0], "b": [0, 0, 0.05, 0, 0, 0]},
            },
        },
        {"start_s": 40, "end_s": 60, "vectors": {"auv2": {"a": [-5, 0, 0, 0, 0, 0]}}},
    ]
    path = mission_file(d, "gaps.yaml")
    mission = load_mission(path)
    a, r, index = mission.formation_at("auv2", 15.0)
    np.testing.assert_allclose(a, [2.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(r, [0.1, 0, 0, 0, 0, 0])
    assert index == 0
    a, r, index = mission.formation_at("auv2", 30.0)
    np.testing.assert_allclose(a, [3.0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(r, np.zeros(6))
    assert index == 0
    a, _, index = mission.formation_at("auv2", 40.0)  # 40 < t ≤ 60: not yet at exactly 40
    np.testing.assert_allclose(a, [3.0, 0, 0, 0, 0, 0])
    assert index == 0
    a, _, index = mission.formation_at("auv2", 40.5)
    np.testing.assert_allclose(a, [-5, 0, 0, 0, 0, 0])
    assert index == 1
    # auv3 is named only by the first segment: its value at 20 s is held from then on.
    a, r, index = mission.formation_at("auv3", 50.0)
    np.testing.assert_allclose(a, [0, -2, 1.0, 0, 0, 0])
    np.testing.assert_array_equal(r, np.zeros(6))
    assert index == 0


def test_formation_before_an_agents_first_segment_is_zero() -> None:
    """The module-level schedule (used on commands as well as missions) gives a zero vector and
    index −1 before the first segment that names the agent, and the segment's value from its start."""
    segments = [
        FormationSegment(start_s=10, end_s=20, vectors={"auv2": {"a": [1, 0, 0, 0, 0, 0], "b": [0.1] * 6}}),
    ]
    a, r, index = formation_at(segments, "auv2", 5.0)
    np.testing.assert_array_equal(a, np.zeros(6))
    np.testing.assert_array_equal(r, np.zeros(6))
    assert index == -1
    a, _, index = formation_at(segments, "auv2", 10.0)
    np.testing.assert_allclose(a, [2.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert index == 0
    a, _, index = formation_at(segments, "auv3", 15.0)
    np.testing.assert_array_equal(a, np.zeros(6))
    assert index == -1


def test_schedules_along_many_times_are_the_schedules_at_each(paper_mission: Mission) -> None:
    """``reference_along`` / ``formation_along`` (the vehicles' horizon, the results, the plots)
    give at each time what ``reference_at`` / ``formation_at`` give there alone: segment ends,
    the held value after the last segment, and before a follower's first segment included."""
    paper = paper_mission
    segments = [
        FormationSegment(start_s=10, end_s=20, vectors={"auv2": {"a": [1, 0, 0, 0, 0, 0], "b": [0.1] * 6}}),
        FormationSegment(start_s=40, end_s=60, vectors={"auv2": {"a": [-5, 0, 0, 0, 0, 0]}}),
    ]
    times = np.concatenate([np.linspace(-1.0, 130.0, 263), [0.0, 10.0, 20.0, 30.0, 40.0, 70.0, 110.0]])
    schedules = [
        (paper.reference_along(times), lambda t: paper.reference_at(t)),
        (paper.formation_along("auv3", times), lambda t: paper.formation_at("auv3", t)),
        (formation_along(segments, "auv2", times), lambda t: formation_at(segments, "auv2", t)),
        (formation_along(segments, "auv3", times), lambda t: formation_at(segments, "auv3", t)),
    ]
    for (values, rates, indices), at in schedules:
        for k, t in enumerate(times):
            value, rate, index = at(float(t))
            np.testing.assert_array_equal(values[k], value)
            np.testing.assert_array_equal(rates[k], rate)
            assert indices[k] == index
    assert formation_along(segments, "auv2", np.array([5.0, 15.0]))[2].tolist() == [-1, 0]


@pytest.mark.parametrize("field,value", [("version", True), ("version", 1.0), ("seed", True)])
def test_whole_number_fields_reject_bools_and_floats(
    mission_file: MissionFile, field: str, value: object
) -> None:
    data = paper_data()
    data[field] = value
    path = mission_file(data, "m.yaml")
    with pytest.raises(MissionError, match=field):
        load_mission(path)
