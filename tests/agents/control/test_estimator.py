"""The current estimator (``agents.control.estimator``) against the plant's own integration: the
model at the plant's 0.01 s steps, the estimator at the control step."""

from __future__ import annotations

import numpy as np

from agents.control.estimator import CurrentEstimator
from agents.vehicle.model import VehicleModel

DT = 0.1
CURRENT_NED = np.array([0.2, -0.4, 0.05])


def _fly(torques: float, steps: int = 300) -> tuple[np.ndarray, float]:
    """The estimate's error [m/s] at each step from step 100 on, and the largest angular rate
    flown [rad/s], for a vehicle driven by forces and by torques of amplitude ``torques`` [N·m]."""
    model = VehicleModel()
    plant = model.discrete_step(DT, 10)
    estimator = CurrentEstimator(model, DT, substeps=10)
    state = np.zeros(12)
    state[2] = 10.0
    errors, fastest = [], 0.0
    for k in range(steps):
        tau = np.array(
            [
                15.0 * np.sin(0.05 * k),
                8.0,
                5.0 * np.cos(0.07 * k),
                torques * np.sin(0.3 * k),
                torques * np.cos(0.2 * k),
                torques * np.sin(0.25 * k),
            ]
        )
        measured = np.asarray(plant(state, tau, CURRENT_NED)).ravel()
        estimator.update(state, tau, measured)
        state = measured
        fastest = max(fastest, float(np.abs(state[9:12]).max()))
        if k >= 100:
            errors.append(float(np.linalg.norm(estimator.estimate_ned - CURRENT_NED)))
    return np.array(errors), fastest


def test_the_estimate_converges_on_a_steady_current() -> None:
    errors, _ = _fly(torques=0.0)
    assert errors.max() < 0.02


def test_the_estimate_holds_while_the_vehicle_rolls_and_pitches_fast() -> None:
    # The model misses some of the plant's fast rotation at the control step; that must not be
    # taken for a current (a least squares over the attitude and rate rows did: by 1.5 m/s).
    errors, fastest = _fly(torques=8.0)
    assert fastest > 1.0, "the test must rotate the vehicle fast"
    assert errors.max() < 0.05
