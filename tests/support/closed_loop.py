"""One vehicle flown head-on at a sphere on its reference, in a short closed loop with the
simulation's plant: the CBF tests of the baseline (``test_closed_loop``) and of the fast path
(``test_rti``) fly it."""

from __future__ import annotations

import numpy as np

from agents.agent import AuvAgent, sense_obstacles
from agents.vehicle.model import VehicleModel
from swarm.mission import Mission, mission_from_dict
from swarm.sim.commander import command_for
from swarm.sim.plant import Plant
from swarm.sim.world import obstacles_at, ocean_current_for

OBSTACLE = (8.0, 0.0, 2.0)
OBSTACLE_RADIUS = 1.0


def head_on_mission(**controller: object) -> Mission:
    """One vehicle cruising at 0.7 m/s along x, straight at a sphere sitting on its reference.

    Relaxing the CBF's decay rate is made cheap (W2 = 1): with s_h ≥ 0 safety must then come
    from the constraint's form alone, B(k+1) ≥ s_h·(1 − γ)·B(k) ≥ 0, not from the weight."""
    controller = {"solver": "baseline", "weights": {"cbf_slack": 1.0}, **controller}
    return mission_from_dict(
        {
            "version": 1,
            "name": "head_on",
            "duration_s": 14.0,
            "team": [
                {"id": "auv1", "initial_pose": [0, 0, 2, 0, 0, 0], "initial_velocity": [0.7, 0, 0, 0, 0, 0]}
            ],
            "reference": [
                {"start_s": 0, "end_s": 14, "pose": {"a": [0, 0, 2, 0, 0, 0], "b": [0.7, 0, 0, 0, 0, 0]}}
            ],
            "obstacles": [{"position": list(OBSTACLE), "radius": OBSTACLE_RADIUS}],
            "controller": controller,
        }
    )


def fly(mission: Mission, cbf_slack_nonnegative: bool = True) -> tuple[float, float, int]:
    """Closed loop; returns (min clearance [m], final x [m], solver fallbacks)."""
    model = VehicleModel()
    agent = AuvAgent(mission, "auv1", model, cbf_slack_nonnegative=cbf_slack_nonnegative)
    spec = mission.vehicle("auv1")
    plant = Plant(
        model,
        np.array(spec.initial_pose + spec.initial_velocity, dtype=float),
        mission.timing.control_dt_s,
        mission.timing.plant_dt_s,
        ocean_current_for(mission, 0),
    )
    agent.receive([command_for(mission, 0, 0.0)])
    r_sum = OBSTACLE_RADIUS + mission.controller.safety_radius_m
    clearance = np.inf
    for k in range(mission.n_steps):
        t = k * mission.timing.control_dt_s
        state = plant.state.copy()
        sensed = sense_obstacles(obstacles_at(mission, t), state[:3], mission.sensing_range_m)
        decision = agent.act(k, t, state, sensed)
        plant.make_step(decision.tau)
        clearance = min(clearance, float(np.linalg.norm(plant.state[:3] - np.array(OBSTACLE))) - r_sum)
    return clearance, float(plant.state[0]), agent.controller.failures
