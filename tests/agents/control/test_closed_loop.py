"""Short closed loops with the paper-faithful solver (``baseline``, IPOPT): the CBF keeps a vehicle
out of an obstacle on its path. (``tests/test_rti.py`` flies the fast path past an obstacle.)

The second test is the control experiment: the same run without s_h ≥ 0 (and without the
safety filter, which would otherwise catch it) goes into the obstacle, so the first test's
clearance check is one that can fail.
"""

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


def test_cbf_keeps_vehicle_out_of_obstacle_on_its_path() -> None:
    clearance, final_x, _ = fly(head_on_mission())
    assert clearance >= 0.0, f"the vehicle entered the obstacle's safety sphere (clearance {clearance:.3f} m)"
    # It went around, not merely stopped in front: it is past the obstacle at the end.
    assert final_x > OBSTACLE[0] + OBSTACLE_RADIUS


def test_without_nonnegative_decay_slack_the_vehicle_collides() -> None:
    clearance, _, _ = fly(head_on_mission(safety_filter=False), cbf_slack_nonnegative=False)
    assert clearance < 0.0, (
        "without s_h ≥ 0 the CBF no longer guarantees safety; this run was expected to enter the "
        f"obstacle's safety sphere, but kept clearance {clearance:.3f} m"
    )
