"""Faults a mission (or ``--fault``) asks a run to inject: their kinds, syntax and validation.
"""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from swarm.mission.fields import (
    NonNegativeFloat,
    PositiveFloat,
)
from swarm.strict import Strict

FAULT_KINDS = ("kill", "freeze", "link-down", "solver-fail", "drop-coordinator")
PROCESS_FAULT_KINDS = ("kill", "freeze")
"""Faults that act on a vehicle's process, so only ``swarm run`` can inject them."""
FAULT_SYNTAX = (
    "kill:AGENT@T, freeze:AGENT@T+D, link-down:A-B@T+D, solver-fail:AGENT@T+D, drop-coordinator@T "
    "(T, D in seconds of mission time)"
)


class FaultSpec(Strict):
    """A fault injected into a ``swarm run``, at mission time ``at_s``.

    - ``kill``: the agent's process is killed (SIGKILL) by the launcher;
    - ``freeze``: the agent's process is stopped (SIGSTOP) for ``duration_s`` seconds of wall
      time (in lockstep the mission clock waits for it), then continued;
    - ``link-down``: the acoustic link between ``link[0]`` and ``link[1]`` carries nothing, either
      way, for ``duration_s`` seconds of mission time (the link emulator drops it);
    - ``solver-fail``: the agent's solver fails every step for ``duration_s`` seconds;
    - ``drop-coordinator``: the base computer goes silent: no command reaches AUV1 after ``at_s``
      (the mission clock, which stands for physical time, goes on)."""

    kind: Literal["kill", "freeze", "link-down", "solver-fail", "drop-coordinator"]
    """What fails (the list above)."""
    at_s: NonNegativeFloat
    """When [s of mission time]; within the mission."""
    duration_s: PositiveFloat | None = None
    """How long [s]: for ``freeze``, ``link-down`` and ``solver-fail`` only."""
    agent: str | None = None
    """The agent it acts on: for ``kill``, ``freeze`` and ``solver-fail`` only."""
    link: tuple[str, str] | None = None
    """The two agents of the cut link: for ``link-down`` only."""

    @model_validator(mode="after")
    def _fields_of_kind(self) -> FaultSpec:
        needs = {
            "agent": self.kind in ("kill", "freeze", "solver-fail"),
            "link": self.kind == "link-down",
            "duration_s": self.kind in ("freeze", "link-down", "solver-fail"),
        }
        for name, needed in needs.items():
            if needed != (getattr(self, name) is not None):
                raise ValueError(f"a {self.kind} fault {'needs' if needed else 'takes no'} {name}")
        if self.link is not None and self.link[0] == self.link[1]:
            raise ValueError(f"link {self.link}: a link joins two different agents")
        return self

    def active(self, t: float) -> bool:
        """Whether the fault is in force at mission time t (a kill or a drop stays)."""
        if t < self.at_s - 1e-9:
            return False
        return self.duration_s is None or t < self.at_s + self.duration_s - 1e-9

    def label(self) -> str:
        """The fault in ``--fault`` syntax."""
        target = {"kill": self.agent, "freeze": self.agent, "solver-fail": self.agent}.get(self.kind)
        if self.link is not None:
            target = f"{self.link[0]}-{self.link[1]}"
        when = f"{self.at_s:g}" + (f"+{self.duration_s:g}" if self.duration_s is not None else "")
        return f"{self.kind}{':' + target if target else ''}@{when}"


def parse_fault(text: str) -> dict:
    """``--fault`` syntax to a fault's fields (validated as a ``FaultSpec`` with the mission)."""
    head, at, when = text.partition("@")
    kind, _, target = head.partition(":")
    if not at or kind not in FAULT_KINDS:
        raise ValueError(f"fault {text!r}: expected one of {FAULT_SYNTAX}")
    start, plus, duration = when.partition("+")
    try:
        fields: dict = {"kind": kind, "at_s": float(start)}
        if plus:
            fields["duration_s"] = float(duration)
    except ValueError:
        raise ValueError(f"fault {text!r}: times must be numbers of seconds ({FAULT_SYNTAX})") from None
    if kind == "link-down":
        a, dash, b = target.partition("-")
        if not dash or not a or not b:
            raise ValueError(f"fault {text!r}: a link is written A-B, e.g. link-down:auv1-auv2@60+15")
        fields["link"] = [a, b]
    elif target:
        fields["agent"] = target
    return fields


