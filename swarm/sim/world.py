"""The world's truth that no agent owns: where the obstacles are, the ocean current's seed, and
what the truth says of a vehicle's motion between two control steps (``PlantPeriodGauge``)."""

from __future__ import annotations

import numpy as np

from agents.agent import SensedObstacle
from swarm.mission import Mission
from swarm.sim.plant import OceanCurrent, Plant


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


class PlantPeriodGauge:
    """One vehicle's truth between two control steps, at the plant's resolution: the figures
    that a control step's sample alone would miss.

    For the period from t_k (position p_k) to t_{k+1}, over the plant steps t_k + i·plant_dt,
    i = 1 … S (the last is t_{k+1}):

    - ``obstacle clearance``: min over those plant steps and over every obstacle j of
      ‖p(t) − o_j(t)‖ − r_rb − r_ob,j [m] (the summary's clearance, negative is a collision),
      with each sphere where it is at that plant step; NaN without obstacles;
    - ``chord deviation``: max over those plant steps of ‖p(t_k + i·plant_dt) − (p_k + (i/S)·
      (p_{k+1} − p_k))‖ [m], how far the vehicle strays from the straight chord between its two
      sampled positions. With it, the time series bound the distance between two vehicles at
      every plant step without holding the plant steps (``swarm.results.metrics``).

    All of it is numpy over the (S, J) plant steps × spheres at once.
    """

    def __init__(self, mission: Mission) -> None:
        obstacles = mission.obstacles
        self._centres = np.array([ob.position for ob in obstacles], dtype=float).reshape(-1, 3)
        """Centres at t = 0 [m; NED world], (J, 3)."""
        self._velocities = np.array([ob.velocity for ob in obstacles], dtype=float).reshape(-1, 3)
        """[m/s; NED world], (J, 3)."""
        radii = np.array([ob.radius for ob in obstacles], dtype=float)
        self._reach = radii + mission.controller.safety_radius_m
        """r_ob + r_rb [m], (J,)."""

    def measure(self, t: float, start_position: np.ndarray, plant: Plant) -> tuple[float, float]:
        """(obstacle clearance [m], chord deviation [m]) of the period that ``plant.make_step``
        has just integrated from mission time ``t`` [s] and ``start_position`` [m; NED world], (3,)."""
        positions = plant.substep_states[:, :3]
        n = len(positions)
        fractions = np.arange(1, n + 1) / n
        start = np.asarray(start_position, dtype=float)[:3]
        chord = start + fractions[:, None] * (positions[-1] - start)
        deviation = float(np.max(np.linalg.norm(positions - chord, axis=1)))
        if not len(self._reach):
            return float("nan"), deviation
        times = t + plant.plant_dt * np.arange(1, n + 1)
        centres = self._centres[None, :, :] + times[:, None, None] * self._velocities[None, :, :]
        distances = np.linalg.norm(positions[:, None, :] - centres, axis=2)
        return float(np.min(distances - self._reach)), deviation
