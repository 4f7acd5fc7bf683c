"""Injected solver failures (the mission's ``solver-fail`` faults) around a controller.

Inside a fault's window of mission time the step's solve is skipped and counted as failed: the
controller's ``fallback_step`` with the outcome ``INJECTED_FAILURE`` (the shifted previous plan,
recorded as ``fallback:injected_failure``). The solvers themselves know nothing of faults.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from agents.control.controller import Controller, ControlStep
from agents.control.ocp import OcpParameters
from agents.control.outcome import StepOutcome

WINDOW_TOLERANCE_S = 1e-9
"""A step time within this of a window's edge counts as the edge [s] (step times are sums of dt)."""


class InjectedSolverFailures:
    """``controller`` with its solves failing in ``windows``, (start, end) pairs of mission
    time [s], each from its start up to (not including) its end. Anything but ``make_step`` is
    the controller's own (its ``prepare``, its statistics)."""

    def __init__(self, controller: Controller, windows: Iterable[tuple[float, float]]) -> None:
        self.controller = controller
        self.windows = tuple((float(start), float(end)) for start, end in windows)

    def failing_at(self, t: float) -> bool:
        """Whether the step at mission time ``t`` [s] falls in a window."""
        tol = WINDOW_TOLERANCE_S
        return any(start - tol <= t < end - tol for start, end in self.windows)

    def make_step(self, parameters: OcpParameters, initial: bool = False, *, t: float) -> ControlStep:
        """The controller's step at mission time ``t`` [s], or its fallback step where the
        solve fails by injection."""
        if self.failing_at(t):
            return self.controller.fallback_step(parameters, StepOutcome.INJECTED_FAILURE)
        return self.controller.make_step(parameters, initial=initial)

    def __getattr__(self, name: str) -> Any:
        # Only called for what this class lacks: the controller's own attributes.
        if name == "controller":  # not set yet (e.g. while unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.controller, name)
