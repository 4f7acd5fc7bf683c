"""A vehicle at its speed bound (2 m/s) passing a 3 m sphere, on its path or grazing it, with
the default controller and the safety filter: clear of the sphere (plus r_rb) at every plant
step, not only at the control steps; also while its solver fails for the whole pass and it
flies its shifted plan under the filter."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm.mission import mission_from_dict
from swarm.results import load_run
from swarm.results.summary import compute_summary
from swarm.sim.simulate import simulate

SPEED_M_S = 2.0
"""The controller's default ``linear_speed_limit_m_s``."""


def _pass(lateral_m: float, solver_fails: bool) -> dict:
    mission = {
        "version": 1,
        "name": "graze",
        "duration_s": 16.0,
        "team": [
            {"id": "auv1", "initial_pose": [0, 0, 5, 0, 0, 0], "initial_velocity": [SPEED_M_S, 0, 0, 0, 0, 0]}
        ],
        "reference": [
            {"start_s": 0, "end_s": 16, "pose": {"a": [0, 0, 5, 0, 0, 0], "b": [SPEED_M_S, 0, 0, 0, 0, 0]}}
        ],
        "obstacles": [{"position": [20, lateral_m, 5], "radius": 3.0}],
        "link": {"preset": "propagation"},
    }
    if solver_fails:  # through the pass: the shifted plan, filtered, takes it past the sphere
        mission["faults"] = [{"kind": "solver-fail", "agent": "auv1", "at_s": 8.0, "duration_s": 4.0}]
    return mission


@pytest.mark.parametrize(
    ("lateral_m", "solver_fails"),
    [(1.0, False), (3.4, False), (1.0, True)],
    ids=["on_path", "grazing", "failing"],
)
def test_a_vehicle_at_its_speed_bound_keeps_clear_of_a_large_sphere_at_every_plant_step(
    tmp_path: Path, lateral_m: float, solver_fails: bool
) -> None:
    simulate(mission_from_dict(_pass(lateral_m, solver_fails)), tmp_path)
    team = compute_summary(load_run(tmp_path))["team"]
    assert team["min_obstacle_clearance_plant_m"] >= 0.0
    assert team["min_obstacle_clearance_plant_m"] <= team["min_obstacle_clearance_m"]
    assert team["min_obstacle_clearance_plant_m"] < 0.5, "the pass must come close to the sphere"
