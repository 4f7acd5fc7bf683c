"""What the vehicle must keep clear of, as the OCP's CBF spheres (paper Algorithm 1's φ_ob,i).

Two kinds fill the OCP's sphere slots: the obstacles the sonar reports now, first, then the
other vehicles heard on the acoustic link, nearest first. Each sphere is a centre predicted
along the horizon and a radius that already includes the vehicle's own safety radius r_rb, so
the OCP and the safety filter keep the vehicle's centre outside it. Transport-free and pure.

A heard vehicle's sphere is centred where its last message puts it, carried on at the velocity
it reported (or along the plan it sent), and its radius grows with the message's age by what
the vehicle can have moved off that centre since it was sent (``age_margin_m``). The OCP and
the safety filter both take the radius from here: one definition.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from agents.targets import follow_plan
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


def age_margin_m(spec: ControllerSpec, elapsed_s: np.ndarray, reported_speed_m_s: np.ndarray) -> np.ndarray:
    """How far [m] a heard vehicle can be from its sphere's centre ``elapsed_s`` [s] after its
    message was sent, capped at ``vehicle_age_margin_cap_m``; arrays of one shape, e.g. (M,).

    The centre is p₀ + v₀·min(τ, L) (p₀, v₀ the message's position and NED velocity, |v₀| =
    ``reported_speed_m_s``, L = ``vehicle_prediction_limit_s``); the vehicle is at
    p₀ + ∫₀^τ v(s) ds. While τ ≤ L the gap is ∫₀^τ (v(s) − v₀) ds, and |v(s) − v₀| is at most
    a_max·s (``vehicle_acceleration_bound_m_s2``) and at most V + |v₀|, V = √3 ·
    ``linear_speed_limit_m_s`` (the norm of the body-axis speed box): the gap is at most
    min(½·a_max·τ², (V + |v₀|)·τ). Past L the centre stands still and the vehicle moves on at
    most at V: V·(τ − L) more."""
    elapsed = np.maximum(np.asarray(elapsed_s, dtype=float), 0.0)
    limit = spec.vehicle_prediction_limit_s
    speed_bound = np.sqrt(3.0) * spec.linear_speed_limit_m_s
    predicted = np.minimum(elapsed, limit)
    off_line = np.minimum(
        0.5 * spec.vehicle_acceleration_bound_m_s2 * predicted**2,
        (speed_bound + np.asarray(reported_speed_m_s, dtype=float)) * predicted,
    )
    held = speed_bound * np.maximum(elapsed - limit, 0.0)
    return np.minimum(off_line + held, spec.vehicle_age_margin_cap_m)


def heard_vehicle_radius_m(
    spec: ControllerSpec, age_s: np.ndarray, reported_speed_m_s: np.ndarray, dt: float
) -> np.ndarray:
    """The sphere radius [m] kept around a heard vehicle whose message is ``age_s`` [s] old at
    the step, (M,): 2·r_rb + the larger of ``vehicle_margin_m`` and its age margin one step on
    (``dt`` [s]: the radius serves the OCP's and the safety filter's look at the next step, until
    the next step's spheres replace it). The fixed margin is a floor of the age margin, not added
    to it: both stand for what the other vehicle can do unseen since its message, and a link that
    delivers every step (an age margin of ½·a_max·(2·dt)² = 5 cm) keeps the fixed margin alone. A
    message stamped after the step (a negative age) counts as new."""
    age_margin = age_margin_m(spec, np.maximum(np.asarray(age_s, dtype=float), 0.0) + dt, reported_speed_m_s)
    return 2 * spec.safety_radius_m + np.maximum(spec.vehicle_margin_m, age_margin)


def cbf_spheres(
    spec: ControllerSpec,
    dt: float,
    t: float,
    own_position: np.ndarray,
    obstacles: list[SensedObstacle],
    heard: list[Broadcast],
    forget_after_s: float = float("inf"),
) -> Spheres:
    """The spheres at mission time ``t`` [s] for a vehicle at ``own_position`` [m; NED world]
    (3,): ``obstacles`` (nearest first, as ``sense_obstacles`` gives them) move on at their
    sensed velocity; every vehicle in ``heard`` whose message is at most ``forget_after_s`` [s]
    old moves on from its message at its last reported velocity (with ``leader_prediction:
    plan``, along the plan it sent, then at that velocity) for at most
    ``vehicle_prediction_limit_s``, in a sphere grown with the message's age
    (``heard_vehicle_radius_m``); older ones are dropped. ``dt`` is the stage length [s]."""
    heard = [msg for msg in heard if t - msg.t <= forget_after_s]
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
        centre_velocities = np.where((ages < limit)[:, None], velocities_ned, 0.0)
        if spec.leader_prediction == "plan":
            # Every agent then sends its plan: a vehicle that brakes or turns says so, where its
            # velocity alone would carry the sphere on (a message 1-2 s old, on PSK, by metres).
            for m, msg in enumerate(heard):
                if msg.plan:
                    plan_path, plan_velocities = follow_plan(msg, msg.t + elapsed[m], velocities_ned[m])
                    paths[m] = plan_path
                    centre_velocities[m] = plan_velocities[0] if ages[m] < limit else 0.0
        vehicle_radii = heard_vehicle_radius_m(spec, ages, np.linalg.norm(velocities_ned, axis=1), dt)
        nearest = np.argsort(np.linalg.norm(paths[:, 0] - own_position, axis=1), kind="stable")
        for i, m in enumerate(nearest[:n_vehicle_slots]):
            slot = n_obstacle_slots + i
            centres[slot] = paths[m]
            velocities[slot] = centre_velocities[m]
            radii[slot] = vehicle_radii[m]
            active[slot] = 1.0
    return Spheres(centres, velocities, radii, active)
