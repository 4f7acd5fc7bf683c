"""Tracking targets along the horizon: what paper Algorithm 1's Commands() gives the OCP.

The head tracks the coordinator's reference ξ_r; a follower tracks its leader's state ξ_L plus
its formation vector A_i, both from the leader's last message, predicted over the horizon as
the mission's ``leader_prediction`` says; a vehicle with nothing to track holds a pose. Every
target is a full state ξ (12,) per stage: pose [m; NED world, rad] with roll and pitch clipped
away from the Euler singularity and yaw unwrapped to the vehicle's, then linear velocity
[m/s; body of the target] and angular rates [rad/s; body]. Transport-free and pure.
"""

from __future__ import annotations

import numpy as np

from agents.vehicle.model import N_STATE, body_to_ned, body_to_ned_all, wrap_angle
from swarm.mission import ControllerSpec, reference_along
from swarm.wire import Broadcast, Command, FormationEntry


def unwrap_yaw(yaw: np.ndarray, vehicle_yaw: float) -> np.ndarray:
    """Yaw targets [rad] (n,) moved by whole turns so that the first lies within π of the
    vehicle's yaw [rad] and the rest follow on continuously: the tracking error is then the
    wrapped yaw error."""
    yaw = np.unwrap(yaw)
    return yaw + (vehicle_yaw + wrap_angle(yaw[0] - vehicle_yaw) - yaw[0])


def pose_target(
    poses: np.ndarray, rates: np.ndarray, vehicle_yaw: float, attitude_limit: float
) -> np.ndarray:
    """Full targets (n, 12) from poses [m; NED, rad] (n, 6) and their rates [m/s; NED, rad/s]
    (n, 6): roll and pitch clipped to ±``attitude_limit`` [rad], yaw unwrapped to
    ``vehicle_yaw`` [rad], and the linear velocity expressed in the target's body frame."""
    target = np.zeros((len(poses), N_STATE))
    target[:, :6] = poses
    target[:, 3:5] = np.clip(target[:, 3:5], -attitude_limit, attitude_limit)
    target[:, 5] = unwrap_yaw(target[:, 5], vehicle_yaw)
    # v_body = R(Θ)ᵀ·v_ned for every target, at once.
    target[:, 6:9] = np.einsum("mji,mj->mi", body_to_ned_all(target[:, 3:6]), rates[:, :3])
    target[:, 9:12] = rates[:, 3:6]
    return target


def hold_pose_of(xi_fb: np.ndarray) -> np.ndarray:
    """The pose to hold from state ``xi_fb`` (12,): its position [m; NED] and yaw [rad], level
    (roll and pitch zero), (6,)."""
    return np.concatenate([xi_fb[:3], [0.0, 0.0, xi_fb[5]]])


def hold_target(hold_pose: np.ndarray, vehicle_yaw: float, horizon: int) -> np.ndarray:
    """``hold_pose`` (6,) at rest, its yaw taken within π of ``vehicle_yaw`` [rad], at every one
    of the horizon's N+1 stages, (N+1, 12)."""
    row = np.zeros(N_STATE)
    row[:6] = hold_pose
    row[5] = vehicle_yaw + wrap_angle(row[5] - vehicle_yaw)
    return np.tile(row, (horizon + 1, 1))


def governed_target(
    target: np.ndarray,
    position: np.ndarray,
    reach_m: float | None,
    closing_speed_m_s: float = 0.0,
    dt: float = 0.1,
) -> np.ndarray:
    """A reference governor: ``target`` (N+1, 12), stages ``dt`` [s] apart, brought within
    ``reach_m`` [m] of the vehicle's ``position`` [m; NED] (3,) at its first stage. Unchanged when
    it already is, or when ``reach_m`` is None.

    Along the horizon the governed target moves as the true one does, except toward the vehicle
    (along the gap's direction at stage 0): that part of the true target's motion is left out,
    so the governed target never comes to the vehicle by itself while the true one is still out
    of reach (a leader heading for a follower whose formation vector points the other way would
    otherwise never draw the follower out). On top, it closes on the true target at
    ``closing_speed_m_s`` [m/s]. Where it meets the true target, it is the true target.
    Attitudes stay; velocities [m/s; body of the target] are the governed motion's."""
    if reach_m is None:
        return target
    gap = target[0, :3] - position
    distance = float(np.linalg.norm(gap))
    if distance <= reach_m:
        return target
    direction = gap / distance
    along = (target[:, :3] - target[0, :3]) @ direction
    """How far the true target has moved away from the vehicle by each stage [m] (N+1,)."""
    short = distance - reach_m + np.minimum(along, 0.0) - closing_speed_m_s * dt * np.arange(len(target))
    """How far each stage of the governed target is short of the true one [m] (N+1,)."""
    moved = target.copy()
    moved[:, :3] -= np.maximum(short, 0.0)[:, None] * direction
    rotations = body_to_ned_all(target[:, 3:6])
    velocity_ned = np.einsum("mij,mj->mi", rotations, target[:, 6:9])
    approach = np.minimum(velocity_ned @ direction, 0.0)
    governed = np.where(short > 0.0, closing_speed_m_s - approach, 0.0)
    moved[:, 6:9] = np.einsum("mji,mj->mi", rotations, velocity_ned + governed[:, None] * direction)
    return moved


def reference_target(
    command: Command, times: np.ndarray, vehicle_yaw: float, spec: ControllerSpec
) -> np.ndarray:
    """The head's target: the commanded reference ξ_r at ``times`` [s] (N+1,), (N+1, 12)."""
    poses, rates, _ = reference_along(list(command.reference), times)
    return pose_target(poses, rates, vehicle_yaw, spec.reference_attitude_limit_rad)


def follow_plan(
    msg: Broadcast, times: np.ndarray, beyond_velocity_ned: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Positions [m; NED] (n, 3) and velocities [m/s; NED] (n, 3) at ``times`` [s] (n,) along
    the plan ``msg`` carries: linear between its points, and beyond its end continued from its
    last point at ``beyond_velocity_ned`` [m/s; NED] (3,), or without it at its last segment's
    velocity. The velocity the leader measured is the better guess there: a plan's last
    stages are its least converged, and on a slow modem (a message 3-13 s old against a 2-s
    plan) the whole horizon may lie beyond the plan's end."""
    points = msg.plan_positions()
    plan_times = msg.t + msg.plan_dt * np.arange(len(points))
    segment_velocity = np.diff(points, axis=0) / msg.plan_dt
    index = np.clip(np.searchsorted(plan_times, times, side="right") - 1, 0, len(points) - 2)
    positions = points[index] + segment_velocity[index] * (times - plan_times[index])[:, None]
    velocities = segment_velocity[index]
    if beyond_velocity_ned is not None:
        beyond = times > plan_times[-1]
        positions[beyond] = points[-1] + np.outer(times[beyond] - plan_times[-1], beyond_velocity_ned)
        velocities[beyond] = beyond_velocity_ned
    return positions, velocities


def leader_target(
    leader_msg: Broadcast,
    entry: FormationEntry,
    times: np.ndarray,
    vehicle_yaw: float,
    spec: ControllerSpec,
) -> tuple[np.ndarray, np.ndarray]:
    """A follower's target ξ_L + A_i at ``times`` [s] (N+1,), (N+1, 12), and the leader's
    predicted positions [m; NED] (N+1, 3) for the range constraint. ``entry`` is A_i as the
    leader relays it. ``leader_prediction``: ``hold`` freezes ξ_L and A_i as received (the
    paper); ``extrapolate`` moves the leader on at its reported velocity and yaw rate from its
    message time; ``plan`` follows the path the leader transmitted, when it sent one."""
    n = len(times)
    leader_state = np.asarray(leader_msg.state)
    if spec.leader_prediction == "hold":
        a = np.asarray(entry.value(leader_msg.t))
        row = leader_state.copy()
        row[:6] += a
        row[3:5] = np.clip(row[3:5], -spec.reference_attitude_limit_rad, spec.reference_attitude_limit_rad)
        target = np.tile(row, (n, 1))
        target[:, 5] = unwrap_yaw(target[:, 5], vehicle_yaw)
        return target, np.tile(leader_state[:3], (n, 1))
    leader_velocity_ned = body_to_ned(leader_state[3:6]) @ leader_state[6:9]
    elapsed = times - leader_msg.t
    leader_positions = leader_state[:3] + np.outer(elapsed, leader_velocity_ned)
    if spec.leader_prediction == "plan" and leader_msg.plan:
        leader_positions, _ = follow_plan(leader_msg, times, leader_velocity_ned)
    leader_attitude = np.tile(leader_state[3:6], (n, 1))
    leader_attitude[:, 2] += elapsed * leader_state[11]
    poses = np.hstack([leader_positions, leader_attitude]) + entry.values(times)
    rates = np.hstack([np.tile(leader_velocity_ned, (n, 1)), np.zeros((n, 3))])
    rates[:, 5] = leader_state[11]
    rates += np.asarray(entry.rate)
    return pose_target(poses, rates, vehicle_yaw, spec.reference_attitude_limit_rad), leader_positions
