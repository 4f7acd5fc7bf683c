"""Ground-truth geometry and metrics of a run: positions aligned across agents, obstacle clearances,
leader distances, reconfigurations and tracking errors, all [m; NED world] unless said otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm.mission import MetricsSpec, Segment
from swarm.results.timeseries import POSITION_COLUMNS, Run

# ---- ground-truth geometry ---------------------------------------------------------------------


@dataclass(frozen=True)
class TeamGeometry:
    """True positions of every agent and obstacle on the steps that all files recorded."""

    steps: np.ndarray
    """Step numbers, ascending (n,)."""
    t: np.ndarray
    """Mission time [s] (n,)."""
    positions: dict[str, np.ndarray]
    """Agent id → true position [m; NED world] (n, 3)."""
    obstacle_centres: np.ndarray
    """(n, J, 3) [m; NED world]."""
    obstacle_radii: np.ndarray
    """(n, J) [m]."""


def _rows_at(steps: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    order = np.argsort(steps, kind="stable")
    return order[np.searchsorted(steps[order], wanted)]


def _aligned(columns: dict[str, np.ndarray], name: str, steps: np.ndarray, missing: Any) -> np.ndarray:
    """Column ``name`` of one agent at ``steps``, ``missing`` where the agent has no row."""
    values = columns[name]
    out = np.full(len(steps), missing, dtype=values.dtype if values.dtype.kind in "fc" else object)
    present = np.isin(steps, columns["step"])
    out[present] = values[_rows_at(columns["step"], steps[present])]
    return out


def team_geometry(run: Run) -> TeamGeometry:
    """Align every agent and the obstacles on the steps any agent recorded. An agent without a row
    at a step (lost: killed, or its process crashed) has NaN positions there, which team metrics
    leave out; obstacles missing from obstacles.csv are placed from the mission (the same function
    that wrote the file)."""
    steps = np.unique(np.concatenate([columns["step"] for columns in run.agents.values()]))
    dt = run.mission.timing.control_dt_s
    t = steps * dt
    positions: dict[str, np.ndarray] = {}
    for agent_id, columns in run.agents.items():
        positions[agent_id] = np.column_stack([_aligned(columns, c, steps, np.nan) for c in POSITION_COLUMNS])
        recorded_t = _aligned(columns, "t", steps, np.nan)
        t = np.where(np.isnan(recorded_t), t, recorded_t)
    n_obstacles = run.n_obstacles or len(run.mission.obstacles)
    centres = np.zeros((len(steps), n_obstacles, 3))
    radii = np.zeros((len(steps), n_obstacles))
    recorded = run.obstacles.get("step", np.zeros(0)) if run.n_obstacles else np.zeros(0)
    in_file = np.isin(steps, recorded)
    if in_file.any():
        rows = _rows_at(recorded, steps[in_file])
        for j in range(n_obstacles):
            centres[in_file, j] = np.column_stack([run.obstacles[f"o{j}_{axis}"][rows] for axis in "xyz"])
            radii[in_file, j] = run.obstacles[f"o{j}_r"][rows]
    for k in np.nonzero(~in_file)[0]:
        for j, (centre, radius) in enumerate(run.mission.obstacle_spheres(float(t[k]))):
            centres[k, j], radii[k, j] = centre, radius
    return TeamGeometry(steps, t, positions, centres, radii)


def obstacle_clearances(geometry: TeamGeometry, r_rb: float) -> dict[str, np.ndarray]:
    """Agent id → (n, J) surface clearance ‖p_i − o_j‖ − r_rb − r_ob [m]; negative is a collision."""
    return {
        agent_id: np.linalg.norm(p[:, None, :] - geometry.obstacle_centres, axis=2)
        - r_rb
        - geometry.obstacle_radii
        for agent_id, p in geometry.positions.items()
    }


def inter_agent_distance_bounds(run: Run, geometry: TeamGeometry) -> np.ndarray:
    """A lower bound [m] on the distance between each pair of agents over every plant step of
    every control period both flew, from the time series alone, (n_pairs · periods,).

    Over the period from step k to k+1 each vehicle stays within its ``chord_deviation_m`` (δ) of
    the straight chord between its two sampled positions, and both vehicles' plant steps fall at
    the same times, the same fraction s of the way along their chords. So at every plant step
    ‖p_a − p_b‖ ≥ min over s ∈ [0, 1] of ‖r_k + s·(r_{k+1} − r_k)‖ − δ_a − δ_b, with r = p_a − p_b
    (the minimum of a straight segment's distance to the origin, in closed form). The bound is
    below the truth by at most δ_a + δ_b (a few millimetres at the paper's speeds); a period
    without both ends recorded (a vehicle's last step, a lost vehicle) gives none, and files
    written before ``chord_deviation_m`` existed give NaN."""
    steps = geometry.steps
    consecutive = np.nonzero(steps[1:] == steps[:-1] + 1)[0]
    deviations = {
        agent_id: _aligned(columns, "chord_deviation_m", steps, np.nan) if "chord_deviation_m" in columns
        else np.full(len(steps), np.nan)
        for agent_id, columns in run.agents.items()
    }
    order = run.mission.chain_order()
    bounds = []
    for i, a in enumerate(order):
        for b in order[i + 1 :]:
            relative = geometry.positions[a] - geometry.positions[b]
            start, end = relative[consecutive], relative[consecutive + 1]
            direction = end - start
            length2 = np.einsum("ij,ij->i", direction, direction)
            along = np.divide(
                -np.einsum("ij,ij->i", start, direction),
                length2,
                out=np.zeros(len(length2)),
                where=length2 > 0,
            )
            nearest = start + np.clip(along, 0.0, 1.0)[:, None] * direction
            slack = deviations[a][consecutive] + deviations[b][consecutive]
            bounds.append(np.linalg.norm(nearest, axis=1) - slack)
    return np.concatenate(bounds) if bounds else np.zeros(0)


def leader_distances(run: Run, geometry: TeamGeometry) -> dict[str, np.ndarray]:
    """Follower id → centre distance to the leader it followed at each step [m] (n,), chain
    order: the mission's leader, or after a reconfiguration the one its ``leader`` column names;
    NaN while it followed no one (detached) or either vehicle has no row."""
    out: dict[str, np.ndarray] = {}
    for agent_id in run.mission.chain_order():
        mission_leader = run.mission.vehicle(agent_id).leader
        if mission_leader is None:
            continue
        columns = run.agents[agent_id]
        if "leader" in columns:
            followed = _aligned(columns, "leader", geometry.steps, mission_leader)
        else:
            followed = np.full(len(geometry.steps), mission_leader, dtype=object)
        distance = np.full(len(geometry.steps), np.nan)
        for leader in set(followed) - {"-"}:
            if leader in geometry.positions:
                at = followed == leader
                delta = geometry.positions[agent_id][at] - geometry.positions[leader][at]
                distance[at] = np.linalg.norm(delta, axis=1)
        out[agent_id] = distance
    return out


def reconfigurations(run: Run) -> list[dict[str, Any]]:
    """Every change of the leader an agent followed, from its ``leader`` column: time, agent,
    from, to ("-": followed no one, holding)."""
    events = []
    for agent_id, columns in run.agents.items():
        if "leader" not in columns or not len(columns["leader"]):
            continue
        leaders = columns["leader"]
        for k in np.nonzero(leaders[1:] != leaders[:-1])[0] + 1:
            events.append(
                {
                    "t": float(columns["t"][k]),
                    "agent": agent_id,
                    "from": str(leaders[k - 1]),
                    "to": str(leaders[k]),
                }
            )
    return sorted(events, key=lambda e: (e["t"], e["agent"]))


@dataclass(frozen=True)
class TrackingSeries:
    """Truth tracking error of one agent and the windows it is judged on."""

    t: np.ndarray
    error: np.ndarray
    """‖p − reference position‖ [m] (n,)."""
    reference: np.ndarray
    """The position the agent should be at [m; NED world] (n, 3)."""
    settled: np.ndarray
    """t ≥ settle_s (n,) bool."""
    steady: np.ndarray
    """Settled and outside transients, obstacle neighbourhoods and out-of-range requests (n,) bool."""


Schedule = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""Times [s] (M,) → a nominal target's pose [m; NED, rad] (M, 6) and its rate (M, 6)."""


def _switch_mask(
    t: np.ndarray,
    along: Schedule,
    breakpoints: Iterable[float],
    metrics: MetricsSpec,
    speed_bound_m_s: float,
) -> np.ndarray:
    """True within the transient of each switch of the schedule ``along`` sampled at ``t`` (n,).

    A switch is a breakpoint (a segment's start or end) where the schedule jumps: its value
    (pose [m, rad]) by more than ``switch_jump_m`` or its rate [m/s, rad/s] by more than
    ``switch_rate_jump_m_s``, left against right of it. Joints of continuous pieces are none. The
    transient starts at the first step where the new piece is in force (at the breakpoint where
    the schedule already has its new value there, else just after it) and lasts
    ``transient_s`` plus the catch-up time: the position jump J [m] over the speed the vehicle
    can gain on its moving target: ``speed_bound_m_s`` less the target's speed just after the
    switch, at least ``MIN_SPEED_MARGIN_FRACTION`` of the bound. No controller within the speed bound
    reaches a target that jumped J sooner than J over that margin, so before then the error is
    the catch-up, not a tracking error."""
    inside = np.zeros(len(t), dtype=bool)
    if not len(t):
        return inside
    for tau in sorted(set(breakpoints)):
        if tau <= t[0]:
            continue  # nothing was flown before: the schedule's start is no switch
        eps = 1e-6 * max(1.0, abs(tau))
        values, rates = along(np.array([tau - eps, tau, tau + eps]))
        jump = np.max(np.abs(values[2] - values[0])) > metrics.switch_jump_m
        jump |= np.max(np.abs(rates[2] - rates[0])) > metrics.switch_rate_jump_m_s
        if not jump:
            continue
        new_at_tau = np.allclose(values[1], values[2], atol=1e-9)
        new_at_tau &= np.allclose(rates[1], rates[2], atol=1e-9)
        in_force = t >= tau if new_at_tau else t > tau
        if not in_force.any():
            continue
        start = t[np.argmax(in_force)]
        position_jump = float(np.linalg.norm(values[2, :3] - values[0, :3]))
        # (below switch_jump_m, what is seen across the 2·eps is the motion, not a jump)
        margin = max(
            speed_bound_m_s - float(np.linalg.norm(rates[2, :3])), MIN_SPEED_MARGIN_FRACTION * speed_bound_m_s
        )
        catch_up_s = position_jump / margin if position_jump > metrics.switch_jump_m else 0.0
        # The tolerance keeps a step at exactly the transient's end out of it despite rounding in t.
        inside |= (t >= start) & (t < start + metrics.transient_s + catch_up_s - 1e-9)
    return inside


def _after(mask: np.ndarray, t: np.ndarray, seconds: float) -> np.ndarray:
    """``mask`` (n,) widened forward in time: also true up to ``seconds`` after each true step."""
    out = mask.copy()
    last: float | None = None
    for i in range(len(t)):
        if mask[i]:
            last = float(t[i])
        elif last is not None and t[i] < last + seconds - 1e-9:
            out[i] = True
    return out


def _breakpoints(segments: Iterable[Segment]) -> list[float]:
    """Every start and end of ``segments`` [s]: where a schedule may change piece."""
    return [time for segment in segments for time in (segment.start_s, segment.end_s)]


MIN_SPEED_MARGIN_FRACTION = 0.1
"""The catch-up speed is taken as at least this fraction of the vehicle's speed bound, so that a
reference at the speed bound does not make every later step a transient."""


def tracking_series(run: Run, geometry: TeamGeometry | None = None) -> dict[str, TrackingSeries]:
    """Agent id → truth tracking error. The head is judged against η_r,pos(t); a follower
    against p_L(t) + A_i,pos(t), with p_L its leader's TRUE position at the same step.

    Steady windows (``TrackingSeries.steady``) leave out, besides t < ``settle_s``:
    - the transient of every switch of the agent's nominal target, η_r + Σ A_j over the chain
      from the head down to it (``_switch_mask``: ``transient_s`` plus the catch-up time). A
      switch of a formation vector above a follower moves the follower's target as much as one
      of its own;
    - the times its target lies within r_ob + r_rb + ``obstacle_margin_m`` of an obstacle, and
      for a follower the times any vehicle above it in the chain was so (its target is that
      leader's true position, pushed off the path by the avoidance), widened by ``transient_s``
      after each;
    - for a follower, times its formation vector asks for more than d_c."""
    geometry = team_geometry(run) if geometry is None else geometry
    mission = run.mission
    metrics = mission.metrics
    t = geometry.t
    poses, _, _ = mission.reference_along(t)
    reference = poses[:, :3]
    settled = t >= metrics.settle_s
    reach = geometry.obstacle_radii + mission.controller.safety_radius_m + metrics.obstacle_margin_m
    speed_bound = mission.controller.linear_speed_limit_m_s

    def nominal(chain: tuple[str, ...]) -> Schedule:
        def along(times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            values, rates, _ = mission.reference_along(times)
            for agent_id in chain:
                vectors, vector_rates, _ = mission.formation_along(agent_id, times)
                values, rates = values + vectors, rates + vector_rates
            return values, rates

        return along

    out: dict[str, TrackingSeries] = {}
    chain: tuple[str, ...] = ()
    near_above = np.zeros(len(t), dtype=bool)
    """Whether some vehicle above this one in the chain had its target near an obstacle (n,)."""
    breakpoints = _breakpoints(mission.reference)
    for agent_id in mission.chain_order():
        leader = mission.vehicle(agent_id).leader
        if leader is None:
            target = reference
            excluded = np.zeros(len(t), dtype=bool)
        else:
            chain = (*chain, agent_id)
            breakpoints += _breakpoints(s for s in mission.formation if agent_id in s.vectors)
            vectors, _, _ = mission.formation_along(agent_id, t)
            offset = vectors[:, :3]
            target = geometry.positions[leader] + offset
            excluded = np.linalg.norm(offset, axis=1) > mission.communication_range_m
            excluded |= _after(near_above, t, metrics.transient_s)
        excluded |= _switch_mask(t, nominal(chain), breakpoints, metrics, speed_bound)
        near = np.zeros(len(t), dtype=bool)
        if reach.shape[1]:
            distances = np.linalg.norm(target[:, None, :] - geometry.obstacle_centres, axis=2)
            near = (distances <= reach).any(axis=1)
        excluded |= near
        near_above = near_above | near
        error = np.linalg.norm(geometry.positions[agent_id] - target, axis=1)
        out[agent_id] = TrackingSeries(t, error, target, settled, settled & ~excluded)
    return out


# ---- summary ---------------------------------------------------------------------------------


def _json_safe(value: Any) -> Any:
    """Plain Python types for json; NaN and infinities become None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_json_safe(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        return number if math.isfinite(number) else None
    return value


def _finite(values: np.ndarray) -> np.ndarray:
    """The values that exist (NaN marks a vehicle without data at a step)."""
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def _min(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.min(values)) if values.size else None


def _max(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.max(values)) if values.size else None


def _rms(values: np.ndarray) -> float | None:
    values = _finite(values)
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else None


def _fraction(mask: np.ndarray) -> float | None:
    return float(np.mean(mask)) if mask.size else None


