"""The shared acoustic medium and its MAC (link_emulator.channel, link_emulator.mac), by hand.

Frames of 32 B at 80 bit/s (3.2 s on the air), sound at 1500 m/s, jitter and loss off, no fixed
latency unless said:

- half duplex: a vehicle that is transmitting loses what comes in meanwhile, both ways;
- collisions: two receptions overlapping at a receiver are both lost, there only; receptions
  that do not overlap both arrive; two frames sent back to back collide at a receiver whose
  propagation delays make them overlap (the reason for the guard time);
- the TDMA schedule of the M64 preset (2 s slots + d_c/c guard, odd places in the chain first)
  by hand; under TDMA the agents'
  steps to transmit and the channel's slot starts agree, nothing collides and nothing is lost to
  half duplex; unslotted ALOHA at the same load does collide;
- presets: their frame sizes and medium, sourced values; fixed frames are padded.
"""

from __future__ import annotations

import numpy as np
import pytest

from link_emulator.channel import AcousticChannel
from link_emulator.mac import mac_schedule, slot_order
from link_emulator.settings import LinkSettings

FSK = {
    "preset": "micromodem_fsk",
    "mac": "none",
    "jitter_s": 0.0,
    "fixed_latency_s": 0.0,
}
AIR = 32 * 8 / 80.0  # 3.2 s


def channel(order: list[str] | None = None, **overrides: object) -> AcousticChannel:
    return AcousticChannel(LinkSettings(**{**FSK, **overrides}), 20.0, seed=0, order=order)


def run(ch: AcousticChannel, offers: list[tuple[float, str]], positions: dict, until: float) -> dict:
    """Offer one 10-B frame per (time, sender), in time order, and collect every delivery."""
    got: dict[str, list[str]] = {vid: [] for vid in positions}
    times = sorted({t for t, _ in offers} | {until})
    for t in times:
        senders = {s: b"x" * 10 for when, s in offers if when == t}
        if senders:
            ch.transmit(t, senders, positions)
        for receiver, items in ch.due(t).items():
            got[receiver] += [sender for sender, _ in items]
    return got


def test_fixed_frames_are_padded_and_the_presets_carry_their_sources_numbers() -> None:
    fsk = LinkSettings(preset="micromodem_fsk").resolve()
    assert fsk.air_time_s(1) == fsk.air_time_s(32) == pytest.approx(3.2)
    assert fsk.air_time_s(33) == pytest.approx(6.4)  # two frames
    m64 = LinkSettings(preset="m64").resolve()
    assert (m64.bit_rate_bps, m64.frame_bytes, m64.slot_frames) == (64.0, 8, 2)
    assert m64.air_time_s(8) == pytest.approx(1.0)  # one 8-B packet a second
    psk = LinkSettings(preset="micromodem_psk").resolve()
    assert (psk.frame_bytes, psk.codec, psk.mac, psk.shared_medium) == (256, "acoustic", "tdma", True)
    for old in ("ideal", "propagation", "modem", "acoustic"):
        link = LinkSettings(preset=old).resolve()
        assert (link.codec, link.mac, link.shared_medium, link.frame_bytes) == (
            "msgpack",
            "none",
            False,
            None,
        )


def test_half_duplex_a_transmitting_vehicle_hears_nothing_both_ways() -> None:
    # a sends over [0, 3.2]; b, 15 m away, sends over [1, 4.2]. a's frame reaches b over
    # [0.01, 3.21] while b sends: lost; b's reaches a over [1.01, 4.21] while a sends: lost.
    positions = {"a": np.zeros(3), "b": np.array([15.0, 0, 0])}
    ch = channel()
    run(ch, [(0.0, "a"), (1.0, "b")], positions, until=10.0)
    links = ch.link_summary()
    assert links["a->b"]["dropped_half_duplex"] == 1 and links["a->b"]["delivered"] == 0
    assert links["b->a"]["dropped_half_duplex"] == 1 and links["b->a"]["delivered"] == 0
    # The perfect medium of the older presets delivers both.
    perfect = channel(shared_medium=False)
    got = run(perfect, [(0.0, "a"), (1.0, "b")], positions, until=10.0)
    assert got == {"a": ["b"], "b": ["a"]}


def test_overlapping_receptions_collide_at_the_receiver_only() -> None:
    # a and b send 1 s apart; c hears both overlapping: both lost at c. a and b each hear the
    # other's frame while sending: half duplex, not collision.
    positions = {"a": np.zeros(3), "b": np.array([10.0, 0, 0]), "c": np.array([5.0, 5.0, 0])}
    ch = channel()
    got = run(ch, [(0.0, "a"), (1.0, "b")], positions, until=10.0)
    links = ch.link_summary()
    assert links["a->c"]["dropped_collision"] == 1 and links["b->c"]["dropped_collision"] == 1
    assert got["c"] == []
    assert links["a->b"]["dropped_collision"] == 0 and links["a->b"]["dropped_half_duplex"] == 1


def test_receptions_that_do_not_overlap_both_arrive() -> None:
    # a's frame occupies c over [0.0067, 3.2067]; b's, sent at 3.3, over [3.3067, 6.5067].
    positions = {"a": np.zeros(3), "b": np.array([20.0, 0, 0]), "c": np.array([10.0, 0, 0])}
    ch = channel()
    got = run(ch, [(0.0, "a"), (3.3, "b")], positions, until=10.0)
    assert got["c"] == ["a", "b"]
    assert ch.link_summary()["a->c"]["mean_delay_s"] == pytest.approx(AIR + 10.0 / 1500)
    # b heard a's frame over [0.0133, 3.2133], before its own started: delivered too.
    assert got["b"] == ["a"] and got["a"] == ["b"]


def test_back_to_back_frames_collide_where_propagation_makes_them_overlap() -> None:
    # a sends over [0, 3.2], b right after over [3.2, 6.4]: no guard. c is 15 m from a and 1 m
    # from b: a's frame occupies c until 3.2 + 0.01, b's from 3.2 + 0.00067: 9.3 ms of overlap.
    positions = {"a": np.zeros(3), "b": np.array([16.0, 0, 0]), "c": np.array([15.0, 0, 0])}
    ch = channel()
    got = run(ch, [(0.0, "a"), (AIR, "b")], positions, until=10.0)
    assert got["c"] == []
    assert ch.link_summary()["a->c"]["dropped_collision"] == 1
    # A guard of d_c / c = 13.3 ms after each frame separates them.
    guarded = channel()
    got = run(guarded, [(0.0, "a"), (AIR + 20.0 / 1500, "b")], positions, until=10.0)
    assert got["c"] == ["a", "b"]


def test_tdma_schedule_of_the_m64_preset_by_hand() -> None:
    link = LinkSettings(preset="m64").resolve()
    schedule = mac_schedule(link, ["auv1", "auv2", "auv3"], 20.0, seed=0)
    guard = 20.0 / 1500.0
    slot = 2.0 + guard  # two 8-B packets at 64 bit/s, then the guard
    assert schedule.slot_s == pytest.approx(slot) and schedule.cycle_s == pytest.approx(3 * slot)
    # Slots: auv1, auv3, auv2 (odd places in the chain first: auv2's never follows auv1's directly).
    assert schedule.order == ("auv1", "auv3", "auv2")
    assert slot_order(["a", "b", "c", "d", "e"]) == ("a", "c", "e", "b", "d")
    assert schedule.next_start("auv1", 0.0) == 0.0
    assert schedule.next_start("auv3", 0.0) == pytest.approx(slot)
    assert schedule.next_start("auv2", 0.0) == pytest.approx(2 * slot)
    assert schedule.next_start("auv1", 0.05) == pytest.approx(3 * slot)
    # At 0.1-s steps: auv3's first slot (2.0133 s) starts within step 20, [2.0, 2.1).
    steps = [k for k in range(200) if schedule.starts_within("auv3", k * 0.1, 0.1)]
    assert steps[:3] == [20, 80, 140]  # 2.0133, 8.0533, 14.0933 s
    explicit = mac_schedule(LinkSettings(preset="m64", guard_s=0.5).resolve(), ["a", "b"], 20.0, 0)
    assert explicit.slot_s == pytest.approx(2.5)


def _fly_mac(mac: str, seconds: float, seed: int = 3) -> AcousticChannel:
    """Three vehicles within d_c, transmitting whenever the MAC lets them, at 0.1-s steps."""
    order = ["auv1", "auv2", "auv3"]
    positions = {"auv1": np.zeros(3), "auv2": np.array([12.0, 0, 0]), "auv3": np.array([6.0, 9.0, 0])}
    ch = AcousticChannel(LinkSettings(preset="micromodem_fsk", mac=mac), 20.0, seed=seed, order=order)
    for k in range(int(round(seconds / 0.1))):
        t = k * 0.1
        sending = {v: b"y" * 16 for v in order if ch.schedule.starts_within(v, t, 0.1)}
        ch.transmit(t, sending, positions)
        ch.due(t)
    return ch


def test_tdma_never_collides_and_aloha_at_the_same_load_does() -> None:
    tdma = _fly_mac("tdma", 200.0).totals()
    assert tdma.sent > 100
    assert tdma.dropped_collision == 0 and tdma.dropped_half_duplex == 0 and tdma.dropped_queue == 0
    assert tdma.delivered + 2 * 3 >= tdma.sent  # all but the last cycle's, still in flight
    aloha = _fly_mac("aloha", 200.0).totals()
    assert aloha.sent == tdma.sent  # one transmission per vehicle and cycle, as TDMA
    assert aloha.dropped_collision + aloha.dropped_half_duplex > 0


def test_tdma_transmissions_start_at_their_slot() -> None:
    # A transmission offered at the step its slot falls in goes on the air at the slot's start.
    ch = AcousticChannel(
        LinkSettings(preset="m64", jitter_s=0.0, fixed_latency_s=0.0), 20.0, seed=0, order=["a", "b"]
    )
    positions = {"a": np.zeros(3), "b": np.array([15.0, 0, 0])}
    ch.transmit(2.0, {"b": b"z" * 16}, positions)  # b's slot starts at 2.0133 s
    assert ch.due(4.0) == {"a": [], "b": []}
    assert ch.due(4.1)["a"] == [("b", b"z" * 16)]
    assert ch.link_summary()["b->a"]["mean_delay_s"] == pytest.approx(20.0 / 1500 + 2.0 + 15.0 / 1500)


def test_a_frame_lost_to_its_loss_draw_still_collides_with_another() -> None:
    # p(d) = (d/d_c)^50: certain loss at d_c = 20 m (a to c), ~1e-15 at 10 m (b to c). a's frame
    # is lost at c to the loss draw, yet its energy there still destroys b's overlapping frame.
    positions = {"a": np.zeros(3), "b": np.array([10.0, 5.0, 0]), "c": np.array([20.0, 0, 0])}
    ch = channel(loss_at_range=1.0, loss_exponent=50.0)
    got = run(ch, [(0.0, "a"), (1.0, "b")], positions, until=10.0)
    links = ch.link_summary()
    assert links["a->c"]["dropped_loss"] == 1
    assert links["b->c"]["dropped_collision"] == 1 and got["c"] == []
