"""The world's truth that no agent owns: where the obstacles are, and the ocean current's seed."""

from __future__ import annotations

import numpy as np

from agents.agent import SensedObstacle
from swarm.mission import Mission
from swarm.sim.plant import OceanCurrent


def obstacles_at(mission: Mission, t: float) -> list[SensedObstacle]:
    """Every obstacle at mission time t, as a perfect sensor would report it."""
    return [
        SensedObstacle(ob.position_at(t), np.asarray(ob.velocity, dtype=float), float(ob.radius))
        for ob in mission.obstacles
    ]


def ocean_current_for(mission: Mission, agent_index: int) -> OceanCurrent:
    """The current one vehicle's plant feels: the mission's mean, with a Gauss-Markov variation
    seeded from the mission seed and the vehicle's place in the team (reproducible per vehicle)."""
    spec = mission.current
    gm = spec.gauss_markov
    return OceanCurrent(
        mean_ned=np.asarray(spec.velocity_ned, dtype=float),
        std_m_s=gm.std_m_s if gm else 0.0,
        time_constant_s=gm.time_constant_s if gm else 1.0,
        seed=(mission.seed * 1_000_003 + agent_index) % (2**32),
    )
