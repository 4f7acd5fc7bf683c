"""The acoustic channel model, pure and seeded: who hears a transmission, and when.

Acoustic is a broadcast medium: every transmission is offered to every other vehicle, and the
channel decides per receiver. ``IdealChannel`` is the paper's proximity graph E(t) (eq. 3):
instant, lossless delivery within d_c, nothing beyond. The same interface serves the
single-process simulation and the link-emulator process.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LinkCounters:
    sent: int = 0
    delivered: int = 0
    dropped_range: int = 0
    dropped_loss: int = 0
    delay_sum_s: float = 0.0
    delay_max_s: float = 0.0

    def as_dict(self) -> dict[str, float | int]:
        mean = self.delay_sum_s / self.delivered if self.delivered else 0.0
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped_range": self.dropped_range,
            "dropped_loss": self.dropped_loss,
            "mean_delay_s": mean,
            "max_delay_s": self.delay_max_s,
        }


@dataclass
class IdealChannel:
    range_m: float
    """d_c [m]."""
    counters: dict[str, LinkCounters] = field(default_factory=dict)

    def deliver(
        self, transmissions: Mapping[str, bytes], positions: Mapping[str, np.ndarray]
    ) -> dict[str, list[tuple[str, bytes]]]:
        """Deliveries due now, per receiver, as (sender, payload). ``positions`` are the true
        positions [m; NED] of every vehicle at the time of transmission."""
        inbox: dict[str, list[tuple[str, bytes]]] = {receiver: [] for receiver in positions}
        for sender, payload in transmissions.items():
            for receiver in positions:
                if receiver == sender:
                    continue
                link = self.counters.setdefault(f"{sender}->{receiver}", LinkCounters())
                link.sent += 1
                distance = float(np.linalg.norm(positions[sender] - positions[receiver]))
                if distance > self.range_m:
                    link.dropped_range += 1
                    continue
                link.delivered += 1
                inbox[receiver].append((sender, payload))
        return inbox
