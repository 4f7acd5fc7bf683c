"""The mission generator (``swarm generate``) and its spec: the same mission for the same seed,
every mission a valid mission file within the spec's ranges, and a spec with a bad value refused
with the field named. No mission is flown here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from swarm.campaign.generate import GenerationError, generate_mission
from swarm.campaign.spec import GeneratorSpec, SpecError, load_spec
from swarm.cli import app
from swarm.mission import Mission, load_mission
from tests.support.repo import REPO_ROOT

SPEC_FILE = REPO_ROOT / "mission_files" / "campaign" / "spec.yaml"
SEEDS = range(120)


@pytest.fixture(scope="module")
def spec() -> GeneratorSpec:
    return load_spec(SPEC_FILE)


@pytest.fixture(scope="module")
def missions(spec: GeneratorSpec) -> list[Mission]:
    return [generate_mission(spec, seed).mission for seed in SEEDS]


def test_the_same_seed_gives_the_same_mission_and_another_seed_another(spec: GeneratorSpec) -> None:
    first, again = generate_mission(spec, 7), generate_mission(spec, 7)
    assert first.data == again.data and first.mission == again.mission
    assert generate_mission(spec, 8).data != first.data
    assert first.mission.name == "gen-0007"


def _within(value: float, bounds: tuple[float, float], slack: float = 1e-6) -> bool:
    return bounds[0] - slack <= value <= bounds[1] + slack


def test_every_mission_respects_the_spec(spec: GeneratorSpec, missions: list[Mission]) -> None:
    d_c = spec.team.communication_range_m
    r_rb = missions[0].controller.safety_radius_m
    for mission in missions:
        assert _within(mission.duration_s, spec.duration_s)
        assert _within(len(mission.team), spec.team.vehicles)
        assert mission.communication_range_m == d_c and mission.metrics.settle_s == spec.settle_s
        assert mission.reference[-1].end_s == pytest.approx(mission.duration_s)
        # The head's reference: continuous, never faster than the cruise speed, within its depth band.
        times = np.arange(0.0, mission.duration_s, 0.05)
        poses, rates, _ = mission.reference_along(times)
        assert np.abs(np.diff(poses[:, :3], axis=0)).max() < 0.1
        assert np.abs(np.diff(poses[:, 5])).max() < 0.05
        assert np.linalg.norm(rates[:, :2], axis=1).max() <= spec.team.cruise_speed_m_s + 1e-6
        assert _within(poses[:, 2].min(), spec.reference.depth_m, 1e-3)
        assert _within(poses[:, 2].max(), spec.reference.depth_m, 1e-3)
        # Formations: at most the switches asked, min_gap_s apart; every vector within the ranges.
        assert len(mission.formation) - 1 <= spec.formation.switches[1]
        starts = [segment.start_s for segment in mission.formation]
        assert all(b - a >= spec.formation.min_gap_s - 0.1 for a, b in zip(starts, starts[1:], strict=False))
        # ... and the last one leaves the chain settle_after_last_s to settle before the end.
        tail = max(spec.formation.min_gap_s, spec.formation.settle_after_last_s)
        assert len(starts) == 1 or mission.duration_s - starts[-1] >= tail - 0.1
        for segment in mission.formation:
            for vector in segment.vectors.values():
                length = float(np.linalg.norm(vector.a[:3]))
                jitter = 1 + spec.formation.lateral_jitter
                beyond = np.multiply(spec.formation.beyond_d_c_factor, d_c)
                assert _within(
                    length, np.multiply(spec.formation.separation_m, (1, jitter)), 0.01
                ) or _within(length, beyond, 0.01)
        # Obstacles, the current, the starts.
        assert _within(len(mission.obstacles), spec.obstacles.count)
        positions = np.array([v.initial_pose[:3] for v in mission.team])
        for obstacle in mission.obstacles:
            assert _within(obstacle.radius, spec.obstacles.radius_m, 1e-3)
            speed = float(np.linalg.norm(obstacle.velocity))
            assert speed == 0 or _within(speed, spec.obstacles.speed_m_s, 1e-3)
            clearance = np.linalg.norm(positions - obstacle.position, axis=1) - obstacle.radius - r_rb
            assert clearance.min() >= spec.obstacles.start_clearance_m - 1e-3
        assert np.linalg.norm(mission.current.velocity_ned) <= spec.current.speed_m_s[1] + 1e-3
        if mission.current.gauss_markov is not None:
            assert _within(mission.current.gauss_markov.std_m_s, spec.current.std_m_s, 1e-3)
        gaps = np.linalg.norm(positions[:, None] - positions[None, :], axis=2) + np.eye(len(positions)) * 1e9
        assert gaps.min() >= spec.initial.min_separation_m - 1e-3


def test_the_missions_hold_every_kind_the_spec_names(missions: list[Mission]) -> None:
    d_c = missions[0].communication_range_m
    rates = np.array([segment.pose.b for mission in missions for segment in mission.reference])
    climbing, turning = np.abs(rates[:, 2]) > 1e-9, np.abs(rates[:, 5]) > 1e-9
    assert (turning & ~climbing).any(), "a level turn"
    assert (turning & climbing).any(), "a helix"
    assert (~turning & climbing).any(), "a depth change"
    speeds = {round(float(np.linalg.norm(r[:2])), 3) for r in rates[~turning & ~climbing]}
    assert len(speeds) > len(missions), "lines at many speeds"
    moving = [ob for mission in missions for ob in mission.obstacles if any(ob.velocity)]
    static = [ob for mission in missions for ob in mission.obstacles if not any(ob.velocity)]
    assert moving and static
    beyond = [
        vector
        for mission in missions
        for segment in mission.formation[1:]
        for vector in segment.vectors.values()
        if np.linalg.norm(vector.a[:3]) > d_c
    ]
    assert beyond, "a switch that asks for more than d_c"
    outside = [
        v
        for mission in missions
        for v in mission.team
        if v.leader is not None
        and np.linalg.norm(np.subtract(v.initial_pose[:3], mission.vehicle(v.leader).initial_pose[:3])) > d_c
    ]
    assert outside, "a follower that starts out of range"
    assert any(mission.current.gauss_markov is not None for mission in missions)
    assert any(len(mission.team) == 2 for mission in missions) and any(len(m.team) == 8 for m in missions)


def test_swarm_generate_writes_mission_files_that_load(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["generate", str(SPEC_FILE), "--seed", "3", "--count", "2", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    files = sorted(tmp_path.glob("*.yaml"))
    assert [f.name for f in files] == ["gen-0003.yaml", "gen-0004.yaml"]
    assert load_mission(files[0]) == generate_mission(load_spec(SPEC_FILE), 3).mission
    assert files[0].read_text().startswith("# Generated by `swarm generate`")


def _spec_with(tmp_path: Path, **changes: object) -> Path:
    data = yaml.safe_load(SPEC_FILE.read_text())
    for dotted, value in changes.items():
        node = data
        *parents, last = dotted.split("__")
        for part in parents:
            node = node[part]
        node[last] = value
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"reference__speed_m_s": [0.3, 1.4]}, ["reference", "cruise speed"]),
        ({"obstacles__radius_m": [3.0, 0.3]}, ["obstacles.radius_m", "low must not exceed high"]),
        ({"obstacles__radius_m": [-1.0, 0.3]}, ["obstacles.radius_m", "≥ 0"]),
        ({"formation__separation_m": [3, 25]}, ["formation.separation_m", "d_c"]),
        ({"formation__beyond_d_c_factor": [0.9, 1.2]}, ["formation.beyond_d_c_factor", "above 1"]),
        ({"current__probability": 1.5}, ["current.probability"]),
        ({"obstacles__kinds": {"sideways": 1}}, ["obstacles.kinds.sideways"]),
        ({"team__colour": "red"}, ["team.colour", "Extra inputs"]),
        ({"duration_s": [0, 10]}, ["duration_s", "positive"]),
    ],
)
def test_the_spec_refuses_bad_values_naming_the_field(
    tmp_path: Path, changes: dict, words: list[str]
) -> None:
    with pytest.raises(SpecError) as raised:
        load_spec(_spec_with(tmp_path, **changes))
    message = str(raised.value)
    assert all(word in message for word in words), message
    result = CliRunner().invoke(app, ["generate", str(_spec_with(tmp_path, **changes))])
    assert result.exit_code == 2


def test_a_spec_that_allows_no_valid_mission_stops_with_the_reason(tmp_path: Path) -> None:
    spec = load_spec(
        _spec_with(tmp_path, initial__min_separation_m=100.0, team__vehicles=[3, 3], max_draws=5)
    )
    with pytest.raises(GenerationError, match=r"seed 0: no valid mission in 5 draws: .*start .* apart"):
        generate_mission(spec, 0)


def test_the_documented_ranges_are_the_spec() -> None:
    from swarm.campaign.spec import spec_table

    page = (REPO_ROOT / "docs" / "campaign.md").read_text(encoding="utf-8")
    documented = page.split("<!-- spec-table: begin -->\n", 1)[1].split("<!-- spec-table: end -->", 1)[0]
    assert documented == spec_table(load_spec(SPEC_FILE)), (
        "docs/campaign.md's range table is out of date: "
        "swarm generate mission_files/campaign/spec.yaml --table"
    )
