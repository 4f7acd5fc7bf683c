"""Targets far from the vehicle: the reference governor (``agents.targets.governed_target``) and
two closed loops it exists for, flown by ``swarm simulate``'s driver with the default solver: a
follower that enters its leader's range with its target about 20 m away, and one whose formation
asks for a separation beyond d_c."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.targets import governed_target
from swarm.mission import mission_from_dict
from swarm.results import load_run
from swarm.results.summary import compute_summary, longest_run
from swarm.sim.simulate import simulate

MAX_STREAK_S = 1.0


def test_the_governor_moves_every_stage_by_one_vector_and_only_beyond_its_reach() -> None:
    target = np.zeros((5, 12))
    target[:, 0] = 10.0 + np.arange(5)  # 10 m ahead along x, moving on at 1 m a stage
    target[:, 6] = 1.0
    position = np.zeros(3)
    moved = governed_target(target, position, 4.0)
    assert np.linalg.norm(moved[0, :3] - position) == pytest.approx(4.0)
    np.testing.assert_allclose(np.diff(moved[:, 0]), 1.0)  # its motion is kept
    np.testing.assert_array_equal(moved[:, 3:], target[:, 3:])
    assert governed_target(target, np.array([8.0, 0, 0]), 4.0) is target  # 2 m away: within reach
    assert governed_target(target, position, None) is target


def test_the_governed_target_does_not_come_to_the_vehicle_by_itself() -> None:
    # The true target 10 m ahead along x and coming toward the vehicle at 0.5 m/s. Kept 4 m
    # ahead with its own motion, it would reach the vehicle by itself and draw it nowhere: the
    # governed one leaves that approach out, and closes only at the closing speed.
    n, dt = 21, 0.1
    k = np.arange(n)
    target = np.zeros((n, 12))
    target[:, 0] = 10.0 - 0.5 * dt * k
    target[:, 6] = -0.5  # body = NED here (level, yaw 0)
    held = governed_target(target, np.zeros(3), 4.0, dt=dt)
    np.testing.assert_allclose(held[:, 0], 4.0, atol=1e-12)
    np.testing.assert_allclose(held[:, 6], 0.0, atol=1e-12)
    closing = governed_target(target, np.zeros(3), 4.0, closing_speed_m_s=1.0, dt=dt)
    np.testing.assert_allclose(closing[:, 0], 4.0 + 1.0 * dt * k, atol=1e-12)
    np.testing.assert_allclose(closing[:, 6], 1.0, atol=1e-12)
    np.testing.assert_array_equal(closing[:, 1:3], 0.0)
    # Where it meets the true target it is the true target: 4.5 m short at stage 0, 1.05 m less
    # a stage (10 m/s closing, the target's own 0.5 m/s approach), met from stage 5 on.
    target[:, 0] = 8.5 - 0.5 * dt * k
    met = governed_target(target, np.zeros(3), 4.0, closing_speed_m_s=10.0, dt=dt)
    np.testing.assert_allclose(met[5:], target[5:], atol=1e-12)
    np.testing.assert_allclose(met[:5, 0], 8.5 - 0.5 * dt * k[:5] - (4.5 - 1.05 * k[:5]), atol=1e-12)
    np.testing.assert_allclose(met[:5, 6], 10.0, atol=1e-12)
    # A target moving away, or sideways, keeps its motion in full.
    target[:, 0] = 10.0 + 0.5 * dt * k
    target[:, 6] = 0.5
    away = governed_target(target, np.zeros(3), 4.0, dt=dt)
    np.testing.assert_allclose(away[:, 0], 4.0 + 0.5 * dt * k, atol=1e-12)
    np.testing.assert_allclose(away[:, 6], 0.5, atol=1e-12)


def _entering_range(offset_x: float) -> dict:
    """The leader heads at 0.5 m/s towards a follower 30 m away, out of range (d_c = 20 m) for
    the first 20 s; its formation vector puts the follower ``offset_x`` ahead of it along x (25 m:
    55 m from the follower, on the far side of the leader, which the governor's 1.5 m reach has
    it close at about 1.5 m/s: 60 s leave it time to settle)."""
    return {
        "version": 1,
        "name": "entering_range",
        "duration_s": 60.0,
        "team": [
            {"id": "auv1", "initial_pose": [0, 0, 2, 0, 0, 0]},
            {"id": "auv2", "leader": "auv1", "initial_pose": [-30, 0, 2, 0, 0, 0]},
        ],
        "reference": [
            {"start_s": 0, "end_s": 60, "pose": {"a": [0, 0, 2, 0, 0, 0], "b": [-0.5, 0, 0, 0, 0, 0]}}
        ],
        "formation": [{"start_s": 0, "end_s": 60, "vectors": {"auv2": {"a": [offset_x, 0, 0, 0, 0, 0]}}}],
        "communication_range_m": 20,
        "link": {"preset": "propagation"},
    }


def _fly(tmp_path: Path, offset_x: float) -> tuple[dict, dict, dict]:
    mission = mission_from_dict(_entering_range(offset_x))
    simulate(mission, tmp_path)
    run = load_run(tmp_path)
    return run.agents["auv1"], run.agents["auv2"], compute_summary(run)["agents"]["auv2"]


def _longest_streak_s(fallback: np.ndarray, dt: float = 0.1) -> float:
    return longest_run(fallback.astype(bool)) * dt


def test_a_follower_entering_range_20_m_from_its_target_reaches_it(tmp_path: Path) -> None:
    leader, follower, summary = _fly(tmp_path, offset_x=2.0)
    error = np.hypot(follower["x"] - (leader["x"] + 2.0), follower["z"] - leader["z"])
    entered = int(np.argmax(follower["mode"] == "track"))
    assert error[entered] > 15.0, "the test must start far from the target"
    assert _longest_streak_s(follower["fallback"]) <= MAX_STREAK_S
    assert summary["solver"]["longest_fallback_streak_s"] <= MAX_STREAK_S
    assert np.max(error[-50:]) < 0.5, "it reaches its target and stays there"
    # On its way the follower passes its leader (its target lies 2 m beyond it), over or under
    # the leader's sphere; away from it, its depth must not wander with its buoyancy.
    gap = np.sqrt(sum((follower[c] - leader[c]) ** 2 for c in "xyz"))
    away = gap[entered:] > 3.0
    assert np.ptp(follower["z"][entered:][away]) < 1.5, "no drift with its buoyancy on the way"


def test_a_formation_beyond_d_c_keeps_the_pair_within_d_c(tmp_path: Path) -> None:
    leader, follower, _ = _fly(tmp_path, offset_x=25.0)  # 25 m ahead of its leader: beyond d_c
    distance = np.sqrt(sum((follower[c] - leader[c]) ** 2 for c in "xyz"))
    entered = int(np.argmax(follower["mode"] == "track"))
    assert _longest_streak_s(follower["fallback"]) <= MAX_STREAK_S
    assert np.all(distance[entered + 10 :] <= 20.0), "within d_c from a second after entry on"
    assert 18.5 < distance[-1] <= 19.6, "as far out as the range allows (d_c − its 0.5 m margin)"


def test_a_vehicle_that_rolled_over_and_back_is_upright_to_its_controller(tmp_path: Path) -> None:
    """The plant integrates the Euler angles as they come, so a vehicle that rolled over once
    and is level again reads φ ≈ −2π; its controller must take that as level, or every plan
    would be refused as implausible (|φ| > 1.4 rad)."""
    from agents.agent import AuvAgent
    from agents.vehicle.model import VehicleModel
    from swarm.sim.commander import command_for

    mission = mission_from_dict(
        {**_entering_range(2.0), "team": _entering_range(2.0)["team"][:1], "formation": []}
    )
    agent = AuvAgent(mission, "auv1", VehicleModel())
    agent.receive([command_for(mission, 0, 0.0)])
    state = np.zeros(12)
    state[2] = 2.0
    for k in range(5):
        state[3] = -2 * np.pi + 0.01  # level, one turn round
        decision = agent.act(k, 0.1 * k, state.copy(), [])
        assert not agent.controller.failures, f"step {k}: refused"
        assert np.isfinite(decision.tau).all()
