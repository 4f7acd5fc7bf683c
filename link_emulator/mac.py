"""The medium-access schedule: when each vehicle may start a transmission.

This module owns the MAC of a shared acoustic medium (``LinkSettings.mac``), as a pure function of
the link, the team and the mission seed, so that the agents (who decide *whether* to transmit at
a step, ``AuvAgent.transmits_at``) and the channel (which puts the frame on the air at its slot's
start) read one schedule.

- ``none``: no schedule; a transmission starts when it is offered (or when the sender's previous
  one has left the air).
- ``tdma``: one slot per vehicle, repeating every cycle of n slots. A slot lasts ``slot_frames``
  frames' air time plus a guard, by default d_c / c: a frame sent at its slot's start has
  reached every vehicle within d_c before the next slot starts, so within d_c no two receptions
  overlap and no vehicle is sent to while it transmits. The slots go to the chain's vehicles at
  odd places first, then those at even places (AUV1, AUV3, …, AUV2, AUV4, …): a vehicle's slot
  then never follows its leader's directly. In chain order it would, and the leader's frame,
  arriving a frame's air time plus the modem's latency after its slot started, would come just
  after the follower's slot had begun: every formation vector relayed down the chain would wait
  a whole cycle at each hop.
- ``aloha``: once per cycle (the TDMA cycle: the same offered load) each vehicle starts at an
  instant drawn uniformly over the cycle, less one slot's air time, independently of the others
  (unslotted ALOHA); receptions that overlap collide. The draws are seeded by (mission seed,
  vehicle index, cycle), so every process computes the same instants.

Times [s] of mission time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from link_emulator.settings import ResolvedLink

TOLERANCE_S = 1e-9
"""A slot starting this much before a step's time still counts as in that step [s]."""


@dataclass(frozen=True)
class MacSchedule:
    """Slot starts of every vehicle (module docstring). ``order``: the team in chain order."""

    kind: str
    order: tuple[str, ...]
    """The vehicles in slot order (``slot_order``)."""
    air_s: float
    """Air time of one full transmission: ``slot_frames`` frames [s]."""
    guard_s: float
    seed: int = 0

    @property
    def slot_s(self) -> float:
        """One vehicle's slot: air time plus guard [s]."""
        return self.air_s + self.guard_s

    @property
    def cycle_s(self) -> float:
        """One round of the team's slots [s]."""
        return len(self.order) * self.slot_s

    def start_in_cycle(self, vehicle: str, cycle: int) -> float:
        """When ``vehicle`` starts transmitting in cycle number ``cycle`` (≥ 0) [s]."""
        index = self.order.index(vehicle)
        if self.kind == "tdma":
            return cycle * self.cycle_s + index * self.slot_s
        u = float(np.random.default_rng([self.seed, index, cycle]).random())
        return cycle * self.cycle_s + u * (self.cycle_s - self.air_s)

    def next_start(self, vehicle: str, t: float) -> float:
        """The first start of ``vehicle`` at or after mission time ``t`` [s]."""
        cycle = max(0, math.floor((t + TOLERANCE_S) / self.cycle_s) - 1)
        while True:
            start = self.start_in_cycle(vehicle, cycle)
            if start >= t - TOLERANCE_S:
                return start
            cycle += 1

    def starts_within(self, vehicle: str, t: float, dt: float) -> bool:
        """Whether ``vehicle`` starts a transmission in [t, t + dt): it transmits at this step."""
        return self.next_start(vehicle, t) < t + dt - TOLERANCE_S


def slot_order(chain: Sequence[str]) -> tuple[str, ...]:
    """TDMA slot order of a chain (head first): its 1st, 3rd, 5th … vehicles, then its 2nd, 4th …"""
    return (*chain[0::2], *chain[1::2])


def mac_schedule(link: ResolvedLink, order: Sequence[str], range_m: float, seed: int) -> MacSchedule | None:
    """The schedule of ``link`` for the team ``order`` (chain order) with d_c = ``range_m`` [m];
    None with ``mac: none``."""
    if link.mac == "none":
        return None
    if link.bit_rate_bps is None or link.frame_bytes is None:
        raise ValueError(f"mac {link.mac!r} needs a bit rate and a frame size")
    guard = link.guard_s
    if guard is None:
        if link.sound_speed_m_s is None:
            raise ValueError(f"mac {link.mac!r} needs a sound speed (or guard_s)")
        guard = range_m / link.sound_speed_m_s
    air = link.air_time_s(link.slot_frames * link.frame_bytes)
    return MacSchedule(link.mac, slot_order(order), air, float(guard), seed)
