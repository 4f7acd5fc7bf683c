"""The mission generator: ordinary mission files drawn from a spec's ranges (``swarm generate``).

Mission ``seed`` is drawn from numpy's PCG64 seeded with ``(GENERATOR_STREAM, seed)`` alone, so
it is the same on every machine and whatever else is generated with it; ``--seed N --count K``
is the missions of seeds N … N+K−1. A draw that the mission loader refuses, or that breaks one
of the spec's own rules (vehicles closer than ``initial.min_separation_m``, an obstacle too near
a start), is drawn again from the same stream, ``max_draws`` times at most.

The reference is built piece by piece (``ReferenceRanges.kinds``); the mission schema's segments
are affine in time, so a curve is a chain of straight chords with its ends on the arc and a yaw
that follows the heading at the arc's turn rate. Positions [m; NED world], velocities [m/s; NED
world], angles [rad], times [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError

from swarm.campaign.spec import GeneratorSpec
from swarm.mission import Mission, mission_from_dict

GENERATOR_STREAM = 0x5EED_CA4A
"""First word of every mission's seed sequence, so that a mission's draws never coincide with
another user of ``default_rng(seed)``."""
END_MARGIN_S = 5.0
"""Obstacle encounters happen at least this long before the mission ends (to be seen through)."""
INNER_TRIES = 50
"""Draws of one formation or one obstacle before the whole mission is drawn again."""


class GenerationError(Exception):
    """No valid mission within the spec's ``max_draws``; the message says what kept failing."""


class _Redraw(Exception):
    """This draw breaks one of the spec's rules; draw the mission again."""


@dataclass(frozen=True)
class Generated:
    """One generated mission: the mission, the data written to its file, and the draws it took."""

    seed: int
    mission: Mission
    data: dict[str, Any]
    draws: int


def mission_name(spec: GeneratorSpec, seed: int) -> str:
    return f"{spec.name}-{seed:04d}"


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1])) if bounds[1] > bounds[0] else float(bounds[0])


def _integer(rng: np.random.Generator, bounds: tuple[int, int]) -> int:
    return int(rng.integers(bounds[0], bounds[1] + 1))


def _choice(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = [name for name, weight in weights.items() if weight > 0]
    p = np.array([weights[name] for name in names], dtype=float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _unit(rng: np.random.Generator, vertical_fraction: float = 1.0) -> np.ndarray:
    """A random direction [NED], its vertical part at most ``vertical_fraction`` of its length."""
    heading = rng.uniform(-math.pi, math.pi)
    vertical = rng.uniform(-vertical_fraction, vertical_fraction)
    horizontal = math.sqrt(max(0.0, 1.0 - vertical**2))
    return np.array([horizontal * math.cos(heading), horizontal * math.sin(heading), vertical])


def _r(values: np.ndarray | list[float], digits: int = 4) -> list[float]:
    """Rounded to ``digits`` decimals, so that a file reads well and loads back to the same value."""
    return [round(float(v), digits) + 0.0 for v in values]


# ---- reference ---------------------------------------------------------------------------------


def _reference(spec: GeneratorSpec, rng: np.random.Generator, duration: float) -> list[dict[str, Any]]:
    """AUV1's reference segments from t = 0 to ``duration``, continuous in position and yaw."""
    ranges = spec.reference
    low, high = ranges.depth_m
    position = np.array([0.0, 0.0, _uniform(rng, (low + 0.2 * (high - low), high - 0.2 * (high - low)))])
    heading = float(rng.uniform(-math.pi, math.pi))
    speed = _uniform(rng, ranges.speed_m_s)
    segments: list[dict[str, Any]] = []
    t = 0.0

    def add(t0: float, t1: float, velocity: np.ndarray, yaw_rate: float) -> None:
        nonlocal position, heading
        a = np.concatenate([position - velocity * t0, [0.0, 0.0, heading - yaw_rate * t0]])
        b = np.concatenate([velocity, [0.0, 0.0, yaw_rate]])
        segments.append(
            {"start_s": round(t0, 4), "end_s": round(t1, 4), "pose": {"a": _r(a, 6), "b": _r(b, 6)}}
        )
        position = position + velocity * (t1 - t0)
        heading = heading + yaw_rate * (t1 - t0)

    def vertical_rate(span: float) -> float:
        """A climb or dive that keeps the depth in its band over ``span`` seconds."""
        rate = _uniform(rng, ranges.vertical_speed_m_s) * (1 if rng.random() < 0.5 else -1)
        if not low <= position[2] + rate * span <= high:
            rate = -rate
        if not low <= position[2] + rate * span <= high:
            rate = 0.0
        return rate

    while t < duration - 1e-9:
        kind = _choice(rng, ranges.kinds)
        span = _uniform(rng, ranges.piece_duration_s)
        if duration - (t + span) < ranges.piece_duration_s[0] / 2:
            span = duration - t  # no sliver of a piece at the end
        if kind == "speed_change":
            speed = _uniform(rng, ranges.speed_m_s)
        if kind in ("line", "speed_change", "depth_change"):
            w = vertical_rate(span) if kind == "depth_change" else 0.0
            horizontal = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
            add(t, t + span, horizontal + np.array([0.0, 0.0, w]), 0.0)
        else:
            radius = _uniform(rng, ranges.turn_radius_m)
            turn_rate = speed / radius * (1 if rng.random() < 0.5 else -1)
            w = vertical_rate(span) if kind == "helix" else 0.0
            chords = max(1, math.ceil(span / ranges.chord_s - 1e-9))
            step = span / chords
            for c in range(chords):
                start_heading, end_heading = heading, heading + turn_rate * step
                # The chord between two points of the arc: its length 2R·sin(Δψ/2), along the mean heading.
                length = 2 * radius * abs(math.sin((end_heading - start_heading) / 2))
                mean = (start_heading + end_heading) / 2
                velocity = np.array([math.cos(mean), math.sin(mean), 0.0]) * length / step
                add(t + c * step, t + (c + 1) * step, velocity + np.array([0.0, 0.0, w]), turn_rate)
        t += span
    segments[-1]["end_s"] = round(duration, 4)
    return segments


# ---- formation -------------------------------------------------------------------------------


def _switch_times(spec: GeneratorSpec, rng: np.random.Generator, duration: float) -> list[float]:
    """Formation switch times, ``min_gap_s`` apart and from the start, the last one at least
    ``settle_after_last_s`` (and ``min_gap_s``) before the end."""
    gap = spec.formation.min_gap_s
    last = duration - max(gap, spec.formation.settle_after_last_s)
    count = _integer(rng, spec.formation.switches)
    count = min(count, max(0, int(last // gap + 1e-9)))
    free = max(0.0, last - gap * count)
    offsets = np.sort(rng.uniform(0.0, free, count)) if count else np.zeros(0)
    return [round(gap * (j + 1) + float(offsets[j]), 1) for j in range(count)]


def _formation_vectors(
    spec: GeneratorSpec,
    rng: np.random.Generator,
    followers: list[str],
    beyond: bool,
    previous: np.ndarray | None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One formation: each follower's A_i [m; NED], along a drawn line with some jitter, and that
    line's direction (within ``max_rotation_deg`` of the ``previous`` one); with ``beyond`` one
    follower is asked for more than d_c."""
    ranges = spec.formation
    d_c = spec.team.communication_range_m
    least_cosine = math.cos(math.radians(ranges.max_rotation_deg)) - 1e-9
    for _ in range(INNER_TRIES):
        direction = _unit(rng, ranges.vertical_fraction)
        if previous is not None and direction.dot(previous) < least_cosine:
            continue
        vectors = {}
        for follower in followers:
            length = _uniform(rng, ranges.separation_m)
            side = rng.normal(size=3)
            side -= side.dot(direction) * direction
            side /= max(np.linalg.norm(side), 1e-9)
            vectors[follower] = direction * length + side * length * rng.uniform(0, ranges.lateral_jitter)
        if beyond:
            far = followers[int(rng.integers(len(followers)))]
            vectors[far] *= _uniform(rng, ranges.beyond_d_c_factor) * d_c / np.linalg.norm(vectors[far])
        targets = np.cumsum([np.zeros(3), *vectors.values()], axis=0)
        gaps = np.linalg.norm(targets[:, None] - targets[None, :], axis=2) + np.eye(len(targets)) * 1e9
        if gaps.min() >= ranges.min_target_separation_m:
            return vectors, direction
    raise _Redraw(
        f"no formation with targets {ranges.min_target_separation_m} m apart in {INNER_TRIES} draws"
    )


def _formation(
    spec: GeneratorSpec, rng: np.random.Generator, followers: list[str], duration: float
) -> list[dict[str, Any]]:
    if not followers:
        return []
    starts = [0.0, *_switch_times(spec, rng, duration)]
    ends = [*starts[1:], duration]
    segments = []
    direction = None
    for index, (start, end) in enumerate(zip(starts, ends, strict=True)):
        beyond = index > 0 and rng.random() < spec.formation.beyond_d_c_probability
        vectors, direction = _formation_vectors(spec, rng, followers, beyond, direction)
        segments.append(
            {
                "start_s": start,
                "end_s": end,
                "vectors": {f: {"a": [*_r(v, 3), 0.0, 0.0, 0.0]} for f, v in vectors.items()},
            }
        )
    return segments


# ---- team ------------------------------------------------------------------------------------


def _team(
    spec: GeneratorSpec, rng: np.random.Generator, ids: list[str], start: np.ndarray, formation: list[dict]
) -> list[dict[str, Any]]:
    """Initial poses: each vehicle off its target by a drawn offset, or (a follower, by chance)
    out of acoustic range of its leader."""
    ranges = spec.initial
    d_c = spec.team.communication_range_m
    positions = []
    for index, agent_id in enumerate(ids):
        offset = _unit(rng) * _uniform(rng, ranges.offset_m)
        if index == 0:
            positions.append(start[:3] + offset)
        elif rng.random() < ranges.outside_d_c_probability:
            positions.append(positions[-1] + _unit(rng, 0.3) * _uniform(rng, ranges.outside_d_c_factor) * d_c)
        else:
            vector = np.asarray(formation[0]["vectors"][agent_id]["a"][:3])
            positions.append(positions[-1] + vector + offset)
    points = np.array(positions)
    gaps = np.linalg.norm(points[:, None] - points[None, :], axis=2) + np.eye(len(points)) * 1e9
    if gaps.min() < ranges.min_separation_m:
        raise _Redraw(f"two vehicles start {gaps.min():.2f} m apart (< {ranges.min_separation_m} m)")
    team = []
    for index, (agent_id, position) in enumerate(zip(ids, positions, strict=True)):
        yaw = start[5] + math.radians(_uniform(rng, ranges.yaw_deg)) * (1 if rng.random() < 0.5 else -1)
        vehicle: dict[str, Any] = {"id": agent_id}
        if index:
            vehicle["leader"] = ids[index - 1]
        vehicle["initial_pose"] = [*_r(position, 3), 0.0, 0.0, round(float(yaw), 4)]
        team.append(vehicle)
    return team


# ---- obstacles -------------------------------------------------------------------------------


def _obstacles(
    spec: GeneratorSpec,
    rng: np.random.Generator,
    reference: Mission,
    starts: np.ndarray,
    duration: float,
    r_rb: float,
) -> list[dict[str, Any]]:
    """Spheres against the head's reference path (``reference``: a mission with that path)."""
    ranges = spec.obstacles
    placed: list[tuple[np.ndarray, np.ndarray, float]] = []
    for _ in range(_integer(rng, ranges.count)):
        for _ in range(INNER_TRIES):
            kind = _choice(rng, ranges.kinds)
            radius = _uniform(rng, ranges.radius_m)
            low, high = ranges.encounter_s
            encounter = min(_uniform(rng, (low, high)), max(0.0, duration - END_MARGIN_S))
            pose, rate, _ = reference.reference_at(encounter)
            along = rate[:3] / max(np.linalg.norm(rate[:3]), 1e-9)
            across = np.cross(along, [0.0, 0.0, 1.0])
            across /= max(np.linalg.norm(across), 1e-9)
            meet = pose[:3]
            if kind == "on_path":
                side = rng.normal(size=3)
                side -= side.dot(along) * along
                side /= max(np.linalg.norm(side), 1e-9)
                centre, velocity = meet + side * radius * rng.uniform(0, ranges.path_offset), np.zeros(3)
            else:
                speed = _uniform(rng, ranges.speed_m_s)
                direction = across * (1 if rng.random() < 0.5 else -1) if kind == "crossing" else -along
                velocity = direction * speed
                centre = meet - velocity * encounter
            outside = np.linalg.norm(starts - centre, axis=1) - radius - r_rb
            if outside.min() < ranges.start_clearance_m:
                continue
            if not velocity.any() and any(
                not v.any() and np.linalg.norm(c - centre) < radius + r + ranges.gap_m for c, v, r in placed
            ):
                continue
            placed.append((centre, velocity, radius))
            break
        else:
            raise _Redraw(f"no place for an obstacle clear of the starts in {INNER_TRIES} draws")
    return [
        {"position": _r(c, 3), **({"velocity": _r(v, 4)} if v.any() else {}), "radius": round(r, 3)}
        for c, v, r in placed
    ]


def _current(spec: GeneratorSpec, rng: np.random.Generator) -> dict[str, Any] | None:
    ranges = spec.current
    if rng.random() >= ranges.probability:
        return None
    speed, heading = _uniform(rng, ranges.speed_m_s), rng.uniform(-math.pi, math.pi)
    return {
        "velocity_ned": _r([speed * math.cos(heading), speed * math.sin(heading), 0.0], 4),
        "gauss_markov": {
            "std_m_s": round(_uniform(rng, ranges.std_m_s), 4),
            "time_constant_s": round(_uniform(rng, ranges.time_constant_s), 1),
        },
    }


# ---- a mission -------------------------------------------------------------------------------


def _draw(spec: GeneratorSpec, rng: np.random.Generator, seed: int) -> tuple[dict[str, Any], Mission]:
    duration = round(_uniform(rng, spec.duration_s), 1)
    n = _integer(rng, spec.team.vehicles)
    ids = [f"auv{i + 1}" for i in range(n)]
    reference = _reference(spec, rng, duration)
    formation = _formation(spec, rng, ids[1:], duration)
    common: dict[str, Any] = {
        "version": 1,
        "name": mission_name(spec, seed),
        "duration_s": duration,
        "seed": int(rng.integers(0, 2**31 - 1)),
        "reference": reference,
    }
    path = mission_from_dict({**common, "team": [{"id": "auv1", "initial_pose": reference[0]["pose"]["a"]}]})
    start, _, _ = path.reference_at(0.0)
    team = _team(spec, rng, ids, start, formation)
    starts = np.array([v["initial_pose"][:3] for v in team])
    r_rb = path.controller.safety_radius_m
    data = {
        **common,
        "team": team,
        "formation": formation,
        "obstacles": _obstacles(spec, rng, path, starts, duration, r_rb),
        "communication_range_m": spec.team.communication_range_m,
        "metrics": {"settle_s": spec.settle_s},
        "link": {"preset": spec.link_preset},
    }
    current = _current(spec, rng)
    if current is not None:
        data["current"] = current
    return data, mission_from_dict(data)


def generate_mission(spec: GeneratorSpec, seed: int) -> Generated:
    """Mission ``seed`` of ``spec``; GenerationError when ``max_draws`` draws give none valid."""
    rng = np.random.default_rng([GENERATOR_STREAM, seed])
    reasons: dict[str, int] = {}
    for draw in range(1, spec.max_draws + 1):
        try:
            data, mission = _draw(spec, rng, seed)
        except _Redraw as exc:
            reasons[str(exc).split(" (")[0]] = reasons.get(str(exc).split(" (")[0], 0) + 1
            continue
        except ValidationError as exc:
            first = exc.errors()[0]
            reason = f"{'.'.join(map(str, first['loc']))}: {first['msg']}"
            reasons[reason] = reasons.get(reason, 0) + 1
            continue
        return Generated(seed, mission, data, draw)
    common = ", ".join(
        f"{reason} ({count}×)" for reason, count in sorted(reasons.items(), key=lambda r: -r[1])
    )
    raise GenerationError(f"seed {seed}: no valid mission in {spec.max_draws} draws: {common}")


def mission_text(generated: Generated, spec_source: str) -> str:
    """The mission file of a generated mission: a line that says where it came from, then YAML."""
    header = f"# Generated by `swarm generate` from {spec_source}, seed {generated.seed}.\n"
    return header + yaml.safe_dump(generated.data, sort_keys=False, width=110, default_flow_style=None)


def write_missions(
    spec: GeneratorSpec, seeds: list[int], out_dir: Path, spec_source: str
) -> list[tuple[Generated, Path]]:
    """Missions of ``seeds`` written as ``out_dir/<name>-<seed>.yaml``; each file is checked to
    load back to the mission generated."""
    from swarm.mission import load_mission

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for seed in seeds:
        generated = generate_mission(spec, seed)
        path = out_dir / f"{generated.mission.name}.yaml"
        path.write_text(mission_text(generated, spec_source))
        if load_mission(path) != generated.mission:
            raise GenerationError(f"{path}: does not load back to the mission generated")
        written.append((generated, path))
    return written
