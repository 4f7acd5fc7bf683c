"""Missions for tests: the paper mission as plain data, a mission written to a file of a test's
own, and a chain of vehicles following a straight reference."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from swarm.mission import Mission, mission_from_dict
from tests.support.repo import PAPER

MissionFile = Callable[..., Path]
"""The ``mission_file`` fixture's type: ``mission_file(data, name="mission.yaml") -> Path``."""


def paper_data() -> dict[str, Any]:
    """mission_files/paper.yaml as a fresh dict, to edit."""
    return yaml.safe_load(PAPER.read_text())


def write_mission(path: Path, data: dict[str, Any]) -> Path:
    """``data`` as a mission file at ``path``, keys in their order; returns ``path``."""
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def chain_mission(positions: list[list[float]], link: dict | None = None, duration_s: float = 5.0) -> Mission:
    """A chain auv1 → auv2 → … starting at ``positions`` (x, y, z): the reference along x at
    0.5 m/s from (0, 0, 2); the i-th follower's (from 0) formation vector (−3, i, 0) m, changing
    by (0, 0.1, 0) m/s."""
    ids = [f"auv{i + 1}" for i in range(len(positions))]
    team = [
        {"id": agent_id, "initial_pose": [*p, 0, 0, 0], **({"leader": ids[i - 1]} if i else {})}
        for i, (agent_id, p) in enumerate(zip(ids, positions, strict=True))
    ]
    return mission_from_dict(
        {
            "version": 1,
            "name": "chain",
            "duration_s": duration_s,
            "team": team,
            "reference": [
                {
                    "start_s": 0,
                    "end_s": duration_s,
                    "pose": {"a": [0, 0, 2, 0, 0, 0], "b": [0.5, 0, 0, 0, 0, 0]},
                }
            ],
            "formation": [
                {
                    "start_s": 0,
                    "end_s": duration_s,
                    "vectors": {
                        agent_id: {"a": [-3, float(i), 0, 0, 0, 0], "b": [0, 0.1, 0, 0, 0, 0]}
                        for i, agent_id in enumerate(ids[1:])
                    },
                }
            ],
            **({"link": link} if link else {}),
        }
    )
