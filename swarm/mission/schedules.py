"""Time schedules of a mission: the reference AUV1 tracks and the formation each follower holds.

A schedule is a list of segments, each an affine function of time p(t) = p0 + v·(t − t0) valid from
its start time; positions [m; NED world], velocities [m/s; NED world], times [s] from mission start.
"""

from __future__ import annotations

import numpy as np
from pydantic import model_validator

from swarm.mission.fields import (
    NonNegativeFloat,
    PositiveFloat,
    Vec6,
)
from swarm.strict import Strict


class AffineVector(Strict):
    """A 6-vector that is affine in mission time: value(t) = a + b·t (paper Table 1)."""

    a: Vec6
    """Constant part [m, m, m, rad, rad, rad]."""
    b: Vec6 = [0.0] * 6
    """Rate [m/s, m/s, m/s, rad/s, rad/s, rad/s]."""

    def value(self, t: float) -> np.ndarray:
        return np.asarray(self.a) + np.asarray(self.b) * t

    def rate(self) -> np.ndarray:
        return np.asarray(self.b, dtype=float)


class Segment(Strict):
    start_s: NonNegativeFloat
    """When the segment starts [s from mission start]."""
    end_s: PositiveFloat
    """When it ends [s from mission start]; after start_s."""

    @model_validator(mode="after")
    def _ordered(self) -> Segment:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class ReferenceSegment(Segment):
    """AUV1's reference pose η_r(t) = a + b·t over [start_s, end_s] (NED, Euler zyx)."""

    pose: AffineVector
    """η_r(t) = a + b·t: position [m; NED world] and Euler angles [rad]."""


class FormationSegment(Segment):
    """Formation vectors A_i(t) = a + b·t of the followers over [start_s, end_s].

    A_i is the offset of follower i from its own leader's pose: target = η_L + A_i, the
    position part in the NED world frame (paper, Fig. 2a and Table 1).
    """

    vectors: dict[str, AffineVector]
    """Follower id → its A_i(t) = a + b·t."""



def _affine_schedule_along(
    segments: list[tuple[Segment, AffineVector]], times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values (M, 6), rates (M, 6) and segment indices (M,) in force at each of ``times`` (M,).
    A segment covers (start, end] (Table 1's "30 < t ≤ 70"); the first also covers its start.
    Between or after segments the last value reached is held."""
    times = np.asarray(times, dtype=float)
    index = np.zeros(len(times), dtype=int)
    for i, (segment, _) in enumerate(segments[1:], start=1):
        index[times > segment.start_s] = i
    a = np.array([vector.a for _, vector in segments], dtype=float)[index]
    b = np.array([vector.b for _, vector in segments], dtype=float)[index]
    end = np.array([segment.end_s for segment, _ in segments])[index]
    held = times > end
    values = a + b * np.where(held, end, times)[:, None]
    rates = np.where(held[:, None], 0.0, b)
    return values, rates, index


def _affine_schedule_at(
    segments: list[tuple[Segment, AffineVector]], t: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Value, rate and index of the segment in force at t (``_affine_schedule_along``)."""
    values, rates, index = _affine_schedule_along(segments, np.array([t]))
    return values[0], rates[0], int(index[0])


def reference_at(segments: list[ReferenceSegment], t: float) -> tuple[np.ndarray, np.ndarray, int]:
    """η_r(t), its rate and the segment index, from a list of reference segments."""
    return _affine_schedule_at([(s, s.pose) for s in segments], t)


def reference_along(
    segments: list[ReferenceSegment], times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``reference_at`` at each of ``times`` [s] (M,) at once: shapes (M, 6), (M, 6), (M,)."""
    return _affine_schedule_along([(s, s.pose) for s in segments], times)


def formation_at(
    segments: list[FormationSegment], agent_id: str, t: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """A_i(t), its rate and the segment index (−1 before any segment names the agent: zero)."""
    values, rates, index = formation_along(segments, agent_id, np.array([t]))
    return values[0], rates[0], int(index[0])


def formation_along(
    segments: list[FormationSegment], agent_id: str, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``formation_at`` at each of ``times`` [s] (M,) at once: shapes (M, 6), (M, 6), (M,)."""
    times = np.asarray(times, dtype=float)
    named = [(s, s.vectors[agent_id]) for s in segments if agent_id in s.vectors]
    if not named:
        return np.zeros((len(times), 6)), np.zeros((len(times), 6)), np.full(len(times), -1)
    values, rates, index = _affine_schedule_along(named, times)
    before = times < named[0][0].start_s
    values[before], rates[before], index[before] = 0.0, 0.0, -1
    return values, rates, index


