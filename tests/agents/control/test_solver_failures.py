"""Solver failures (agents.control.controller): an injected failure takes the fallback, the
previous plan shifted by a step, on both solver paths; unusable solver output is refused."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control.controller import INJECTED_FAILURE, usable_input
from swarm.mission import ControllerSpec


@pytest.mark.parametrize("solver", ["baseline", "rti"])
def test_injected_solver_failure_takes_the_fallback(solver: str) -> None:
    from agents.control.controller import make_controller
    from agents.vehicle.model import VehicleModel
    from tests.support.ocp import INSTANCES

    controller = make_controller(VehicleModel(), ControllerSpec(solver=solver), 0.1, 3)
    parameters = INSTANCES["leader cruising"]()
    first = controller.make_step(parameters)
    assert not first.fallback
    failed = controller.make_step(parameters, injected_failure=True)
    assert failed.fallback and failed.status == f"fallback:{INJECTED_FAILURE}"
    # The fallback is the previous plan shifted by one step.
    np.testing.assert_allclose(failed.tau, first.planned_inputs[1])
    assert controller.failures == 1


def test_unusable_solver_output_is_refused() -> None:
    spec = ControllerSpec()
    assert usable_input(np.array([50.0, -50, 0, 10, -10, 0]), spec)
    assert not usable_input(np.array([np.nan, 0, 0, 0, 0, 0]), spec)
    assert not usable_input(np.array([0, 0, 0, 0, 0, np.inf]), spec)
    assert not usable_input(np.array([51.0, 0, 0, 0, 0, 0]), spec)
    assert not usable_input(np.array([0, 0, 0, 0, -10.5, 0]), spec)
