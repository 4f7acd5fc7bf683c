"""Solver failures (agents.control.controller): an injected failure takes the fallback, the
previous plan shifted by a step, on both solver paths; unusable solver output is refused."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control.controller import usable_input
from agents.control.outcome import StepOutcome
from swarm.mission import ControllerSpec


@pytest.mark.parametrize("solver", ["baseline", "rti"])
def test_injected_solver_failure_takes_the_fallback(solver: str) -> None:
    from agents.control.factory import make_controller
    from agents.control.injection import InjectedSolverFailures
    from agents.vehicle.model import VehicleModel
    from tests.support.ocp import INSTANCES

    controller = make_controller(VehicleModel(), ControllerSpec(solver=solver), 0.1, 3)
    injected = InjectedSolverFailures(controller, [(0.1, 0.2)])
    parameters = INSTANCES["leader cruising"]()
    first = injected.make_step(parameters, t=0.0)
    assert not first.fallback
    failed = injected.make_step(parameters, t=0.1)
    assert failed.fallback and failed.status == f"fallback:{StepOutcome.INJECTED_FAILURE.value}"
    # The fallback is the previous plan shifted by one step.
    np.testing.assert_allclose(failed.tau, first.planned_inputs[1])
    assert controller.failures == 1


def test_step_outcomes_are_recorded_as_the_readers_expect() -> None:
    """Each outcome's ``status`` text in the time series, and the outcome and solver text read
    back from it; only a new plan is no fallback."""
    cases = [
        (StepOutcome.SOLVED, "Solve_Succeeded", "Solve_Succeeded"),
        (StepOutcome.SOLVED, "initial:Solve_Succeeded", "initial:Solve_Succeeded"),
        (StepOutcome.FALLBACK, "max_iterations", "fallback:max_iterations"),
        (StepOutcome.FALLBACK, "error:RuntimeError", "fallback:error:RuntimeError"),
        (StepOutcome.INJECTED_FAILURE, "", "fallback:injected_failure"),
        (StepOutcome.DEADLINE_MISS, "", "deadline_miss"),
    ]
    for outcome, solver_status, text in cases:
        assert outcome.status(solver_status) == text
        assert StepOutcome.parse(text) == (outcome, solver_status)
        assert outcome.fallback == (outcome is not StepOutcome.SOLVED)


def test_injected_failures_fall_in_their_windows_only() -> None:
    from agents.control.injection import InjectedSolverFailures

    windows = InjectedSolverFailures(object(), [(1.0, 1.5), (3.0, 3.2)])
    inside = [0.1 * k for k in range(40) if windows.failing_at(0.1 * k)]
    np.testing.assert_allclose(inside, [1.0, 1.1, 1.2, 1.3, 1.4, 3.0, 3.1])


def test_unusable_solver_output_is_refused() -> None:
    spec = ControllerSpec()
    assert usable_input(np.array([50.0, -50, 0, 10, -10, 0]), spec)
    assert not usable_input(np.array([np.nan, 0, 0, 0, 0, 0]), spec)
    assert not usable_input(np.array([0, 0, 0, 0, 0, np.inf]), spec)
    assert not usable_input(np.array([51.0, 0, 0, 0, 0, 0]), spec)
    assert not usable_input(np.array([0, 0, 0, 0, -10.5, 0]), spec)
