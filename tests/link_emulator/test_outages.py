"""A link outage (a ``link-down`` fault) in the acoustic channel (link_emulator.channel): the
link is cut both ways for its window only, and the drops are counted as outages."""

from __future__ import annotations

import numpy as np

from link_emulator.channel import AcousticChannel


def test_outage_cuts_a_link_both_ways_for_its_window_only() -> None:
    channel = AcousticChannel(range_m=20.0, outages=[("auv1", "auv2", 1.0, 2.0)])
    positions = {"auv1": np.zeros(3), "auv2": np.array([5.0, 0, 0]), "auv3": np.array([0, 5.0, 0])}
    heard = {}
    for t in (0.5, 1.0, 1.5, 2.0):
        inbox = channel.deliver({"auv1": b"from1", "auv2": b"from2"}, positions, t)
        heard[t] = {receiver: sorted(sender for sender, _ in items) for receiver, items in inbox.items()}
    assert heard[0.5]["auv2"] == ["auv1"] and heard[0.5]["auv1"] == ["auv2"]
    for t in (1.0, 1.5):
        assert heard[t]["auv2"] == [] and heard[t]["auv1"] == []
        assert heard[t]["auv3"] == ["auv1", "auv2"]  # only the one link is cut
    assert heard[2.0]["auv2"] == ["auv1"]
    assert channel.counters["auv1->auv2"].dropped_outage == 2
    assert channel.counters["auv2->auv1"].dropped_outage == 2
    assert channel.counters["auv1->auv3"].dropped_outage == 0
