"""The one-step CBF filter alone: whatever the NMPC asks for, the vehicle brakes before a sphere."""

from __future__ import annotations

import numpy as np

from agents.control.safety_filter import SafetyFilter
from agents.vehicle.model import BlueROV2Parameters, VehicleModel
from swarm.sim.plant import OceanCurrent, Plant

DT = 0.1
# Neutrally buoyant, centre of gravity at the origin: a pure surge push stays a straight line, so
# these tests see the filter alone, without an attitude controller.
NEUTRAL = BlueROV2Parameters(buoyancy_n=112.8, center_of_gravity_m=(0.0, 0.0, 0.0))
R_SUM = 1.5  # r_rb + r_ob [m]


def run_toward_obstacle(push_n: float, filtered: bool, steps: int = 150) -> float:
    """A stale plan that keeps pushing at ``push_n`` N straight at an obstacle 6 m ahead, the
    vehicle already at 1 m/s; returns the minimum clearance [m]."""
    model = VehicleModel(NEUTRAL)
    guard = SafetyFilter(model, DT, 1, force_limit_n=50.0, torque_limit_nm=10.0)
    plant = Plant(
        model, np.array([0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0]), DT, 0.01, OceanCurrent(np.zeros(3), 0, 1, 0)
    )
    obstacle = np.array([6.0 + R_SUM, 0.0, 0.0])
    clearance = np.inf
    for _ in range(steps):
        tau = np.array([push_n, 0, 0, 0, 0, 0])
        if filtered:
            tau = guard.filter(
                plant.state,
                tau,
                np.zeros(3),
                obstacle[None, :],
                np.zeros((1, 3)),
                np.array([R_SUM]),
                np.ones(1),
            ).tau
        plant.make_step(tau)
        clearance = min(clearance, float(np.linalg.norm(plant.state[:3] - obstacle)) - R_SUM)
    return clearance


def test_unfiltered_stale_plan_hits_the_obstacle() -> None:
    assert run_toward_obstacle(30.0, filtered=False) < 0.0


def test_filter_brakes_a_stale_plan_before_the_obstacle() -> None:
    clearance = run_toward_obstacle(30.0, filtered=True)
    assert 0.0 <= clearance < 1.0, clearance  # it stops close to, not far from, the sphere


def test_filter_leaves_a_safe_input_untouched() -> None:
    model = VehicleModel()
    guard = SafetyFilter(model, DT, 1, force_limit_n=50.0, torque_limit_nm=10.0)
    state = np.zeros(12)
    tau = np.array([5.0, 1.0, 2.0, 0.1, 0.0, 0.2])
    result = guard.filter(
        state, tau, np.zeros(3), np.array([[20.0, 0, 0]]), np.zeros((1, 3)), np.array([R_SUM]), np.ones(1)
    )
    assert not result.active
    np.testing.assert_array_equal(result.tau, tau)


def test_filter_replaces_non_finite_input() -> None:
    model = VehicleModel()
    guard = SafetyFilter(model, DT, 1, force_limit_n=50.0, torque_limit_nm=10.0)
    result = guard.filter(
        np.zeros(12),
        np.full(6, np.nan),
        np.zeros(3),
        np.array([[20.0, 0, 0]]),
        np.zeros((1, 3)),
        np.array([R_SUM]),
        np.zeros(1),
    )
    assert np.all(np.isfinite(result.tau))


def test_filter_brakes_rather_than_relaxes_where_braking_is_within_the_bounds() -> None:
    """A full push (50 N) at a sphere the vehicle is closing on at 1 m/s, 0.6 m away: braking
    within the force bound meets the constraint, so σ must stay at zero (a weak σ weight once
    made a few mm² of σ cheaper than the braking force, and the vehicle drifted into the margin)."""
    model = VehicleModel(NEUTRAL)
    guard = SafetyFilter(model, DT, 1, force_limit_n=50.0, torque_limit_nm=10.0)
    state = np.array([0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0])
    obstacle = np.array([[0.6 + R_SUM, 0.0, 0.0]])
    args = (np.zeros(3), obstacle, np.zeros((1, 3)), np.array([R_SUM]), np.ones(1))
    result = guard.filter(state, np.array([50.0, 0, 0, 0, 0, 0]), *args)
    assert result.active and result.tau[0] < 0, "it brakes"
    assert result.relaxation < 1e-4
    again = guard.filter(state, result.tau, *args)  # the filtered input meets the filter itself
    assert again.relaxation < 1e-4 and np.allclose(again.tau, result.tau, atol=1e-3)
