"""What the vehicle must keep clear of, as the OCP's CBF spheres (paper Algorithm 1's φ_ob,i).

Two kinds fill the OCP's sphere slots: the obstacles the sonar reports now, first, then the
other vehicles heard on the acoustic link, nearest first. Each sphere is a centre predicted
along the horizon and a radius that already includes the vehicle's own safety radius r_rb, so
the OCP and the safety filter keep the vehicle's centre outside it. Transport-free and pure.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from agents.vehicle.model import body_to_ned_all
from swarm.mission import ControllerSpec
from swarm.wire import Broadcast


@dataclass(frozen=True)
class SensedObstacle:
    """An obstacle as the vehicle's sonar reports it at the current time."""

    position: np.ndarray
    """Centre [m; NED world], (3,)."""
    velocity: np.ndarray
    """[m/s; NED world], (3,)."""
    radius: float
    """r_ob [m]."""


def sense_obstacles(
    obstacles: Iterable[SensedObstacle], own_position: np.ndarray, sensing_range_m: float
) -> list[SensedObstacle]:
    """Obstacles whose surface lies within the sensing range [m] of ``own_position`` [m; NED
    world] (3,), nearest surface first."""
    seen = []
    for ob in obstacles:
        gap = float(np.linalg.norm(ob.position - own_position)) - ob.radius
        if gap <= sensing_range_m:
            seen.append((gap, ob))
    return [ob for _, ob in sorted(seen, key=lambda item: item[0])]


def cbf_slots(spec: ControllerSpec) -> tuple[int, int]:
    """CBF sphere slots of the OCP: (sensed obstacles, heard vehicles)."""
    return spec.max_obstacles, spec.max_heard_vehicles if spec.avoid_vehicles else 0


@dataclass
class Spheres:
    """The CBF spheres of one step, one row per slot (obstacle slots first); S slots, N stages."""

    centres: np.ndarray
    """Centre at each stage [m; NED world], (S, N+1, 3)."""
    velocities: np.ndarray
    """Velocity of each centre now, for the safety filter [m/s; NED world], (S, 3)."""
    radii: np.ndarray
    """Radius to keep the vehicle's centre out of, r_rb included [m], (S,)."""
    active: np.ndarray
    """1.0 for a filled slot, 0.0 for an empty one (far away and switched off), (S,)."""


def cbf_spheres(
    spec: ControllerSpec,
    dt: float,
    t: float,
    own_position: np.ndarray,
    obstacles: list[SensedObstacle],
    heard: list[Broadcast],
) -> Spheres:
    """The spheres at mission time ``t`` [s] for a vehicle at ``own_position`` [m; NED world]
    (3,): ``obstacles`` (nearest first, as ``sense_obstacles`` gives them) move on at their
    sensed velocity; every vehicle in ``heard`` moves on from its message at its last reported
    velocity for at most ``vehicle_prediction_limit_s``. ``dt`` is the stage length [s]."""
    n_obstacle_slots, n_vehicle_slots = cbf_slots(spec)
    n_slots = n_obstacle_slots + n_vehicle_slots
    steps = dt * np.arange(spec.horizon + 1)
    centres = np.zeros((n_slots, spec.horizon + 1, 3))
    centres[:] = own_position + 1e3  # empty slots: far away and switched off
    velocities = np.zeros((n_slots, 3))
    radii = np.ones(n_slots)
    active = np.zeros(n_slots)
    r_rb = spec.safety_radius_m
    for slot, ob in enumerate(obstacles[:n_obstacle_slots]):
        centres[slot] = ob.position + np.outer(steps, ob.velocity)
        velocities[slot] = ob.velocity
        radii[slot] = r_rb + ob.radius
        active[slot] = 1.0
    if n_vehicle_slots and heard:
        # Every vehicle heard, in one array expression: in a large team a vehicle hears dozens.
        limit = spec.vehicle_prediction_limit_s
        states = np.array([msg.state for msg in heard])
        velocities_ned = np.einsum("mij,mj->mi", body_to_ned_all(states[:, 3:6]), states[:, 6:9])
        ages = t - np.array([msg.t for msg in heard])
        elapsed = np.minimum(ages[:, None] + steps, limit)
        paths = states[:, None, :3] + elapsed[:, :, None] * velocities_ned[:, None, :]
        nearest = np.argsort(np.linalg.norm(paths[:, 0] - own_position, axis=1), kind="stable")
        for i, m in enumerate(nearest[:n_vehicle_slots]):
            slot = n_obstacle_slots + i
            centres[slot] = paths[m]
            velocities[slot] = velocities_ned[m] if ages[m] < limit else 0.0
            radii[slot] = 2 * r_rb + spec.vehicle_margin_m
            active[slot] = 1.0
    return Spheres(centres, velocities, radii, active)
