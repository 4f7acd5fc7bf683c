"""The commanded formation schedule as formation entries (``FormationEntry``), each applying
from the control step it starts at: what the head relays ahead, and what a surface briefing
tells every vehicle before the mission clock starts (``link.formation_briefing``)."""

from __future__ import annotations

import math

import numpy as np

from swarm.mission import FormationSegment, Mission, formation_along
from swarm.wire.messages import FormationEntry


def schedule_breakpoints(
    segments: list[FormationSegment], agent_id: str, dt: float, first_step: int, last_step: int
) -> list[tuple[int, FormationEntry]]:
    """The control steps k in (``first_step``, ``last_step``] at which the commanded schedule
    ``formation_at`` of ``agent_id`` leaves the affine line in force at step k − 1 (a new
    segment, or the value held after the last), each with the entry in force from t = k·dt [s]:
    A at that time, its rate, t_eval = k·dt. Evaluated at the control steps' own times, so a
    follower applying an entry at its clock switches at the step the head's schedule does."""
    steps = np.arange(first_step, last_step + 1)
    if len(steps) < 2:
        return []
    times = steps * dt
    values, rates, _ = formation_along(segments, agent_id, times)
    # The line in force at step k − 1, continued to step k: a breakpoint where it misses.
    predicted = values[:-1] + rates[:-1] * (times[1:] - times[:-1])[:, None]
    changed = (np.abs(predicted - values[1:]).max(axis=1) > 1e-9) | (
        np.abs(rates[1:] - rates[:-1]).max(axis=1) > 1e-12
    )
    return [
        (
            int(steps[i + 1]),
            FormationEntry(tuple(values[i + 1].tolist()), tuple(rates[i + 1].tolist()), float(times[i + 1])),
        )
        for i in np.flatnonzero(changed)
    ]


def briefed_entries(mission: Mission, agent_id: str, count: int) -> list[FormationEntry]:
    """The first ``count`` entries of ``agent_id``'s commanded schedule: the one in force at
    step 0 (t_eval 0), then the next breakpoints (``schedule_breakpoints``). Empty for 0."""
    if count <= 0:
        return []
    segments = list(mission.formation)
    dt = mission.timing.control_dt_s
    ends = [s.end_s for s in segments if agent_id in s.vectors]
    if not ends:
        return []
    values, rates, _ = formation_along(segments, agent_id, np.array([0.0]))
    first = FormationEntry(tuple(values[0].tolist()), tuple(rates[0].tolist()), 0.0)
    last_step = math.ceil(max(ends) / dt) + 2
    later = [entry for _, entry in schedule_breakpoints(segments, agent_id, dt, 0, last_step)]
    return [first, *later][:count]
