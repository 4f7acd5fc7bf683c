"""The base computer's logic, transport-free: what it sends AUV1, and when.

Both drivers use it: ``swarm simulate`` in its loop, ``swarm.runtime.coordinator`` over Zenoh.
"""

from __future__ import annotations

from swarm import wire
from swarm.mission import Mission
from swarm.wire.keys import COORDINATOR_ID
from swarm.wire.messages import FORMATION_LEAD_STEPS


class Commander:
    """What the base computer sends AUV1, and when: every ``network.command_period_s``, the
    reference and formation segments of the next ``network.command_horizon_s`` seconds (clipped
    there), until a ``drop-coordinator`` fault silences it."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        dt = mission.timing.control_dt_s
        self.period_steps = max(1, round(mission.network.command_period_s / dt))
        drops = [f.at_s for f in mission.faults if f.kind == "drop-coordinator"]
        self.silent_from_s = min(drops) if drops else None
        self.sent = 0
        self.stopped: dict | None = None
        """Step and time [s] the commands stopped (a ``drop-coordinator`` fault), once they have."""

    def command(self, step: int, t: float) -> wire.Command | None:
        """The command to send at this step, if one is due."""
        if self.silent_from_s is not None and t >= self.silent_from_s - 1e-9:
            if self.stopped is None:
                self.stopped = {"kind": "drop-coordinator", "step": step, "t": t}
            return None
        if step % self.period_steps:
            return None
        self.sent += 1
        return command_for(self.mission, step, t, horizon_s=self.mission.network.command_horizon_s)


def command_for(mission: Mission, step: int, t: float, horizon_s: float | None = None) -> wire.Command:
    """AUV1's reference and the formation schedule from t on: all of it, or (``horizon_s``) the
    segments of [t, t + horizon_s] with the last clipped there. Where the chain relays the
    formation schedule ahead (``link.formation_ahead``), the formation segments cover at least
    the relay's lead (``FORMATION_LEAD_STEPS``) and a command period more: the head can relay
    a segment only as early as it knows it."""
    if horizon_s is None:
        return wire.Command(COORDINATOR_ID, step, t, tuple(mission.reference), tuple(mission.formation))
    formation_horizon_s = horizon_s
    if mission.link.resolve().formation_ahead > 0:
        dt = mission.timing.control_dt_s
        lead_s = FORMATION_LEAD_STEPS * dt + mission.network.command_period_s
        formation_horizon_s = max(horizon_s, lead_s)

    def window(segments: list, end: float) -> tuple:
        kept = [s for s in segments if s.end_s >= t - 1e-9 and s.start_s < end]
        if not kept and segments:
            kept = [segments[-1]]  # past the schedule: its last segment (its end value is held)
        return tuple(s.model_copy(update={"end_s": min(s.end_s, end)}) for s in kept)

    return wire.Command(
        COORDINATOR_ID,
        step,
        t,
        window(mission.reference, t + horizon_s),
        window(mission.formation, t + formation_horizon_s),
    )
