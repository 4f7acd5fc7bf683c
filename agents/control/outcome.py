"""What came of one controller step, and the text the time series records for it.

A step's record keeps two things apart: its outcome (``StepOutcome``: the solver's plan is
used, or the shifted previous plan, or nothing was computed) and the solver's own return text
(IPOPT's ``Solve_Succeeded``, HPIPM's ``max_iterations``, …). The time series' ``status``
column joins them into one string (``StepOutcome.status``); ``StepOutcome.parse`` splits such a
string again, for the readers of a recorded run.
"""

from __future__ import annotations

from enum import Enum

FALLBACK_PREFIX = "fallback:"
"""What the ``status`` text of a step that took the shifted previous plan starts with."""


class StepOutcome(str, Enum):
    """How a controller step ended. The values are names, not the recorded text: write
    ``outcome.status(solver_status)`` to the time series."""

    SOLVED = "solved"
    """The solver's new plan is used; the status is the solver's own text."""
    FALLBACK = "fallback"
    """The solver failed (or its plan was refused): the shifted previous plan is used."""
    INJECTED_FAILURE = "injected_failure"
    """A ``solver-fail`` fault skipped the solve: the shifted previous plan is used."""
    DEADLINE_MISS = "deadline_miss"
    """A real-time step the vehicle's computer missed: nothing was computed, the last input held."""

    @property
    def fallback(self) -> bool:
        """Whether the step's input comes from anything but a new plan (the ``fallback`` column)."""
        return self is not StepOutcome.SOLVED

    def require_fallback(self) -> StepOutcome:
        """This outcome, checked to be one a fallback step can have (``fallback_step``)."""
        if not self.fallback:
            raise ValueError(f"a fallback step cannot have the outcome {self.name}")
        return self

    def status(self, solver_status: str = "") -> str:
        """The ``status`` column's text: the solver's text for ``SOLVED``,
        ``fallback:<solver text>`` for ``FALLBACK``, ``fallback:injected_failure`` and
        ``deadline_miss`` for the other two (which have no solver text)."""
        if self is StepOutcome.SOLVED:
            return solver_status
        if self is StepOutcome.FALLBACK:
            return FALLBACK_PREFIX + solver_status
        if self is StepOutcome.INJECTED_FAILURE:
            return FALLBACK_PREFIX + self.value
        return self.value

    @classmethod
    def parse(cls, status: str) -> tuple[StepOutcome, str]:
        """The outcome and the solver's own text of a recorded ``status`` (``status``'s inverse)."""
        if status == cls.DEADLINE_MISS.value:
            return cls.DEADLINE_MISS, ""
        if status == cls.INJECTED_FAILURE.status():
            return cls.INJECTED_FAILURE, ""
        if status.startswith(FALLBACK_PREFIX):
            return cls.FALLBACK, status[len(FALLBACK_PREFIX) :]
        return cls.SOLVED, status

    @classmethod
    def of(cls, status: str) -> StepOutcome:
        """The outcome of a recorded ``status``."""
        return cls.parse(status)[0]
