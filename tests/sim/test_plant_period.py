"""The truth between two control steps, at the plant's resolution (``Plant.substep_states``,
``swarm.sim.world.PlantPeriodGauge``):

- the sub-step states are the plant's own RK4 steps, one after another;
- the gauge's obstacle clearance and chord deviation are the brute-force figures over every
  plant step and every sphere, moving ones where they are at that plant step;
- a vehicle at speed grazing a large sphere between two control steps: the samples at the
  control steps say it is clear, the plant's resolution says by how much it is not.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.vehicle.model import N_STATE, VehicleModel
from swarm.mission import mission_from_dict
from swarm.sim.plant import OceanCurrent, Plant
from swarm.sim.world import PlantPeriodGauge

DT = 0.1
PLANT_DT = 0.01
SPEED = 1.5
"""Surge speed [m/s] at the start: the fastest the campaigns fly."""
R_RB = 0.5


def mission_with(obstacles: list[dict]):
    return mission_from_dict(
        {
            "version": 1,
            "name": "graze",
            "duration_s": 2.0,
            "timing": {"control_dt_s": DT, "plant_dt_s": PLANT_DT},
            "team": [{"id": "auv1", "initial_pose": [0, 0, 5, 0, 0, 0]}],
            "reference": [{"start_s": 0, "end_s": 2, "pose": {"a": [0, 0, 5, 0, 0, 0]}}],
            "obstacles": obstacles,
            "controller": {"safety_radius_m": R_RB},
        }
    )


def moving_plant(model: VehicleModel) -> Plant:
    """A vehicle at (0, 0, 5) m surging north at ``SPEED``, no current."""
    state = np.zeros(N_STATE)
    state[:3] = [0.0, 0.0, 5.0]
    state[6] = SPEED
    return Plant(model, state, DT, PLANT_DT, OceanCurrent(np.zeros(3), 0.0, 1.0, 0))


TAU = np.array([40.0, 15.0, 0.0, 0.0, 0.0, 8.0])
"""A turning, accelerating input [N, N·m; body], so that the path between samples is curved."""


def test_substep_states_are_the_plants_own_steps(model: VehicleModel) -> None:
    plant = moving_plant(model)
    start = plant.state.copy()
    plant.make_step(TAU)
    states = plant.substep_states
    assert states.shape == (round(DT / PLANT_DT), N_STATE)
    np.testing.assert_array_equal(states[-1], plant.state)
    step = model.discrete_step(PLANT_DT, 1)
    tau, _ = plant.allocation.saturate(TAU)
    x = start
    for i in range(len(states)):
        x = np.asarray(step(x, tau, np.zeros(3))).reshape(-1)
        np.testing.assert_allclose(states[i], x, rtol=0, atol=1e-9)


def test_gauge_is_the_brute_force_minimum_over_plant_steps_and_spheres(model: VehicleModel) -> None:
    obstacles = [
        {"position": [2.0, 1.5, 5.0], "radius": 1.0},
        {"position": [0.5, -3.0, 5.5], "velocity": [0.0, 8.0, 0.0], "radius": 0.7},  # fast, to matter
    ]
    mission = mission_with(obstacles)
    plant = moving_plant(model)
    t = 0.3
    start = plant.state[:3].copy()
    plant.make_step(TAU)
    clearance, deviation = PlantPeriodGauge(mission).measure(t, start, plant)

    positions = plant.substep_states[:, :3]
    n = len(positions)
    expected_clearance = np.inf
    expected_deviation = 0.0
    for i in range(n):
        when = t + (i + 1) * PLANT_DT
        for ob in mission.obstacles:
            distance = float(np.linalg.norm(positions[i] - ob.position_at(when)))
            expected_clearance = min(expected_clearance, distance - R_RB - ob.radius)
        on_chord = start + (i + 1) / n * (positions[-1] - start)
        expected_deviation = max(expected_deviation, float(np.linalg.norm(positions[i] - on_chord)))
    assert clearance == pytest.approx(expected_clearance, abs=1e-12)
    assert deviation == pytest.approx(expected_deviation, abs=1e-12)
    assert deviation > 1e-4  # the input curves the path: a chord is not the path


def test_no_obstacle_is_no_clearance(model: VehicleModel) -> None:
    plant = moving_plant(model)
    start = plant.state[:3].copy()
    plant.make_step(np.zeros(6))
    clearance, deviation = PlantPeriodGauge(mission_with([])).measure(0.0, start, plant)
    assert np.isnan(clearance)
    # Coasting straight on, slowed by drag: off the chord only by where along it, millimetres.
    assert 0 < deviation < 0.01


def test_a_graze_between_control_steps_is_seen_only_at_the_plants_resolution(model: VehicleModel) -> None:
    """A sphere of radius 3 m beside the path, its surface 0.5 mm inside the safety radius at the
    middle of the period: both control steps' samples are clear, the plant's steps are not."""
    plant = moving_plant(model)
    start = plant.state[:3].copy()
    plant.make_step(np.zeros(6))
    positions = plant.substep_states[:, :3]
    middle = positions[len(positions) // 2 - 1]  # t = 0.05 s
    radius, overlap = 3.0, 5e-4
    centre = middle + np.array([0.0, radius + R_RB - overlap, 0.0])  # abeam, to starboard
    mission = mission_with([{"position": centre.tolist(), "radius": radius}])
    clearance, _ = PlantPeriodGauge(mission).measure(0.0, start, plant)

    def sampled(p: np.ndarray) -> float:
        return float(np.linalg.norm(p - centre)) - radius - R_RB

    assert sampled(start) > 0 and sampled(plant.state[:3]) > 0
    assert clearance == pytest.approx(-overlap, abs=1e-9)
