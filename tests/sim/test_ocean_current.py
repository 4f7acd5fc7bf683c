"""The Gauss-Markov ocean current of the plant (swarm.sim.plant.OceanCurrent): its variation is
reproducible by seed and has the stated stationary std, mean and correlation time; with no
variation it stays constant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.sim.plant import OceanCurrent


def current_sequence(
    seed: int, steps: int, dt: float = 1.0, std: float = 0.05, t_c: float = 30.0
) -> np.ndarray:
    current = OceanCurrent(np.array([0.24, 0.18, 0.0]), std, t_c, seed)
    out = np.empty((steps, 3))
    for k in range(steps):
        out[k] = current.velocity_ned
        current.advance(dt)
    return out


def test_ocean_current_is_reproducible_by_seed() -> None:
    a, b = current_sequence(5, 200), current_sequence(5, 200)
    np.testing.assert_array_equal(a, b)
    c = current_sequence(6, 200)
    assert np.max(np.abs(a - c)) > 1e-3


def test_ocean_current_stationary_statistics() -> None:
    seq = current_sequence(1, 20000)
    variation = seq - np.array([0.24, 0.18, 0.0])
    std = variation.std(axis=0)
    np.testing.assert_allclose(std, 0.05, rtol=0.10)
    np.testing.assert_allclose(variation.mean(axis=0), 0.0, atol=0.015)
    # First-order Gauss-Markov: lag-1 autocorrelation exp(−dt/T) = exp(−1/30) ≈ 0.967.
    lag1 = np.mean([np.corrcoef(variation[:-1, i], variation[1:, i])[0, 1] for i in range(3)])
    assert lag1 == pytest.approx(math.exp(-1 / 30), abs=0.01)


def test_constant_current_does_not_vary() -> None:
    seq = current_sequence(1, 50, std=0.0)
    np.testing.assert_array_equal(seq, np.tile([0.24, 0.18, 0.0], (50, 1)))
