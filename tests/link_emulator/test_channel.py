"""The acoustic channel (link_emulator.channel), its settings and the link-budget physics.

- Settings: presets resolve to their documented numbers; explicit fields override one at a time;
  SNR fields outside the acoustic preset, unknown keys and out-of-range values are rejected; a
  dump reloads to the same link.
- Ideal preset: instant, lossless delivery within d_c (exactly at d_c included), nothing beyond.
- Modem timing (jitter and loss off): delay = air time + d/c + latency, by hand; air time grows
  with the payload; a sender's transmissions back up by air time within one call and across
  calls; a bounded transmit queue drops what it cannot hold; the lockstep rule (an arrival in
  (t_k, t_{k+1}] is returned at step k+1).
- due(): time order, ties by sender then schedule order, only what has arrived; every receiver
  ever seen has an entry; counters' mean and max delay.
- Loss: the distance law's empirical rate at d_c/2 and d_c; Gilbert-Elliott bursts of mean
  length 1/p_bad_to_good (against 1/(1 − p) for independent loss); the acoustic preset's loss
  rate follows its SNR-derived PER.
- Physics: Thorp absorption, transmission loss, the four noise components, BPSK BER and PER, by
  hand; SNR falls and PER rises with distance.
- Determinism: the same seed gives the same deliveries whatever the dict order; another seed
  gives others.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from link_emulator import acoustics
from link_emulator.channel import MIN_DELAY_S, TIME_TOLERANCE_S, AcousticChannel, IdealChannel, LinkCounters
from link_emulator.settings import PRESETS, GilbertElliott, LinkSettings

D_C = 20.0
"""Communication range d_c of these tests [m]."""


def at(x: float) -> np.ndarray:
    """A position x metres north of the origin [m; NED]."""
    return np.array([x, 0.0, 0.0])


def quiet_modem(**overrides: object) -> LinkSettings:
    """The modem preset with jitter and loss off, so that delays are exact."""
    return LinkSettings(preset="modem", jitter_s=0.0, loss_at_range=0.0, **overrides)


def air_s(n_bytes: int) -> float:
    """Modem air time by hand: (8·bytes + 512 header bits) / 9600 bit/s [s]."""
    return (8 * n_bytes + 512) / 9600.0


# ---- settings --------------------------------------------------------------------------------
def test_ideal_is_the_default_and_has_no_delay_or_loss() -> None:
    link = LinkSettings().resolve()
    assert link.preset == "ideal"
    assert link.sound_speed_m_s is None and link.bit_rate_bps is None
    assert (link.header_bits, link.fixed_latency_s, link.jitter_s, link.loss_at_range) == (0, 0.0, 0.0, 0.0)
    assert link.gilbert_elliott is None and link.snr is None and link.tx_queue_limit is None
    assert not link.has_delay
    assert link.air_time_s(1000) == 0.0 and link.propagation_s(20.0) == 0.0


def test_modem_preset_numbers() -> None:
    link = LinkSettings(preset="modem").resolve()
    assert link.sound_speed_m_s == 1500.0
    assert link.bit_rate_bps == 9600.0
    assert link.header_bits == 512
    assert link.fixed_latency_s == 0.1
    assert link.jitter_s == 0.05
    assert link.loss_at_range == 0.2 and link.loss_exponent == 2.0
    assert link.tx_queue_limit == 1
    assert link.snr is None and link.has_delay
    assert link.air_time_s(174) == pytest.approx((174 * 8 + 512) / 9600.0)  # 0.1983 s
    assert link.distance_loss(10.0, 20.0) == pytest.approx(0.05)


def test_acoustic_preset_numbers_and_overrides() -> None:
    link = LinkSettings(preset="acoustic").resolve()
    assert link.snr is not None
    assert (link.snr.frequency_khz, link.snr.bandwidth_hz, link.snr.source_level_db) == (26.0, 16000.0, 170.0)
    assert (link.snr.spreading_factor, link.snr.wind_m_s, link.snr.shipping) == (1.5, 5.0, 0.5)
    assert link.loss_at_range == 0.0 and link.bit_rate_bps == 9600.0
    custom = LinkSettings(preset="acoustic", frequency_khz=10.0, loss_at_range=0.1).resolve()
    assert custom.snr is not None and custom.snr.frequency_khz == 10.0 and custom.snr.bandwidth_hz == 16000.0
    assert custom.loss_at_range == 0.1


def test_explicit_fields_override_the_preset_one_at_a_time() -> None:
    modem = LinkSettings(preset="modem").resolve()
    no_jitter = LinkSettings(preset="modem", jitter_s=0.0).resolve()
    assert no_jitter.jitter_s == 0.0
    assert no_jitter.bit_rate_bps == modem.bit_rate_bps and no_jitter.fixed_latency_s == modem.fixed_latency_s
    latency_only = LinkSettings(preset="ideal", fixed_latency_s=0.5).resolve()
    assert latency_only.fixed_latency_s == 0.5 and latency_only.has_delay
    assert latency_only.bit_rate_bps is None and latency_only.sound_speed_m_s is None
    unbounded = LinkSettings(preset="modem", tx_queue_limit=None).resolve()
    assert unbounded.tx_queue_limit == 1  # None means "the preset's", not "unbounded"
    assert set(PRESETS) == {
        "ideal", "propagation", "modem", "acoustic", "m64", "micromodem_fsk", "micromodem_psk"
    }  # fmt: skip


@pytest.mark.parametrize(
    "fields",
    [
        {"preset": "modem", "source_level_db": 160.0},  # SNR field outside the acoustic preset
        {"preset": "ideal", "frequency_khz": 10.0},
        {"preset": "satellite"},
        {"loss_at_range": 1.5},
        {"jitter_s": -0.1},
        {"bit_rate_bps": 0.0},
        {"preset": "acoustic", "spreading_factor": 2.5},
        {"preset": "acoustic", "shipping": 1.2},
        {"tx_queue_limit": -1},
        {"gilbert_elliott": {"p_good_to_bad": 2.0}},
        {"bit_rate": 9600.0},  # unknown key
    ],
)
def test_invalid_settings_are_rejected(fields: dict) -> None:
    with pytest.raises(ValidationError):
        LinkSettings.model_validate(fields)


def test_settings_are_frozen_and_a_dump_reloads_to_the_same_link() -> None:
    settings = LinkSettings(preset="modem", jitter_s=0.0, gilbert_elliott=GilbertElliott())
    with pytest.raises(ValidationError):
        settings.jitter_s = 1.0  # type: ignore[misc]
    again = LinkSettings.model_validate(settings.model_dump(mode="json"))
    assert again == settings and again.resolve() == settings.resolve()


# ---- ideal preset ----------------------------------------------------------------------------
def test_ideal_delivers_instantly_within_range_and_nothing_beyond() -> None:
    channel = IdealChannel(D_C)
    positions = {"a": at(0.0), "b": at(D_C), "c": at(D_C + 0.5)}
    inbox = channel.deliver({"a": b"from-a", "c": b"from-c"}, positions)
    assert inbox == {"a": [], "b": [("a", b"from-a"), ("c", b"from-c")], "c": []}
    summary = channel.link_summary()
    assert summary["a->b"]["delivered"] == 1 and summary["a->b"]["max_delay_s"] == 0.0  # exactly at d_c
    assert summary["a->c"] == {
        "sent": 1, "delivered": 0, "dropped_range": 1, "dropped_loss": 0, "dropped_queue": 0,
        "dropped_outage": 0, "dropped_collision": 0, "dropped_half_duplex": 0,
        "frames_sent": 1, "frames_delivered": 0, "bits_on_air": 48,
        "mean_delay_s": 0.0, "max_delay_s": 0.0, "mean_distance_m": 0.0, "mean_payload_bytes": 0.0,
    }  # fmt: skip
    assert summary["a->b"]["mean_distance_m"] == D_C and summary["a->b"]["mean_payload_bytes"] == len(
        b"from-a"
    )
    assert summary["c->a"]["dropped_range"] == 1 and summary["c->b"]["delivered"] == 1
    assert channel.in_flight == 0
    assert channel.deliver({"a": b"x"}, positions, t=7.3)["b"] == [("a", b"x")]  # same step, any t


def test_ideal_channel_is_an_acoustic_channel_with_the_ideal_preset() -> None:
    channel = IdealChannel(D_C, seed=3)
    assert isinstance(channel, AcousticChannel) and channel.link == LinkSettings().resolve()
    assert AcousticChannel(None, D_C).link.preset == "ideal"


def test_deliver_without_time_is_refused_on_a_link_with_delays() -> None:
    channel = AcousticChannel(LinkSettings(preset="modem"), D_C, seed=0)
    with pytest.raises(ValueError, match="pass the mission time"):
        channel.deliver({"a": b"x"}, {"a": at(0.0), "b": at(5.0)})


def test_a_sender_needs_a_position() -> None:
    with pytest.raises(ValueError, match="no position"):
        IdealChannel(D_C).deliver({"z": b"x"}, {"a": at(0.0)})


# ---- modem timing ----------------------------------------------------------------------------
def test_modem_delay_is_air_time_plus_travel_plus_latency() -> None:
    channel = AcousticChannel(quiet_modem(), D_C, seed=0)
    payload = bytes(100)
    expected = (100 * 8 + 512) / 9600.0 + 15.0 / 1500.0 + 0.1  # 0.136667 + 0.01 + 0.1 = 0.246667 s
    channel.transmit(2.0, {"a": payload}, {"a": at(0.0), "b": at(15.0)})
    assert channel.due(2.0) == {"a": [], "b": []}
    assert channel.due(2.0 + expected - 1e-6)["b"] == []
    assert channel.due(2.0 + expected)["b"] == [("a", payload)]
    assert channel.counters["a->b"].delay_max_s == pytest.approx(expected, abs=1e-12)
    assert expected == pytest.approx(0.2466667, abs=1e-6)


def test_air_time_scales_with_payload_size() -> None:
    delays = {}
    for n_bytes in (100, 300):
        channel = AcousticChannel(quiet_modem(), D_C, seed=0)
        channel.transmit(0.0, {"a": bytes(n_bytes)}, {"a": at(0.0), "b": at(15.0)})
        channel.due(10.0)
        delays[n_bytes] = channel.counters["a->b"].delay_max_s
    assert delays[300] - delays[100] == pytest.approx(200 * 8 / 9600.0, abs=1e-12)  # 0.1667 s


def test_transmissions_in_one_call_back_up_by_air_time() -> None:
    channel = AcousticChannel(quiet_modem(tx_queue_limit=5), D_C, seed=0)
    positions = {"a": at(0.0), "b": at(15.0)}
    channel.transmit(0.0, {"a": [b"first" + bytes(95), b"second" + bytes(94)]}, positions)
    first = air_s(100) + 0.01 + 0.1
    assert channel.due(first)["b"] == [("a", b"first" + bytes(95))]
    assert channel.due(first + air_s(100) - 1e-6)["b"] == []
    assert channel.due(first + air_s(100))["b"] == [("a", b"second" + bytes(94))]


def test_transmissions_across_calls_back_up_and_counters_hold_mean_and_max_delay() -> None:
    channel = AcousticChannel(quiet_modem(), D_C, seed=0)
    positions = {"a": at(0.0), "b": at(15.0)}
    channel.transmit(0.0, {"a": bytes(100)}, positions)
    channel.transmit(0.1, {"a": bytes(100)}, positions)  # a is still on the air until 0.1367 s
    channel.due(5.0)
    first = air_s(100) + 0.01 + 0.1  # 0.246667 s
    second = (air_s(100) - 0.1) + air_s(100) + 0.01 + 0.1  # waits 0.036667 s: 0.283333 s
    counters = channel.counters["a->b"]
    assert counters.delivered == 2
    assert counters.as_dict()["mean_delay_s"] == pytest.approx((first + second) / 2, abs=1e-12)
    assert counters.as_dict()["max_delay_s"] == pytest.approx(second, abs=1e-12)
    assert second == pytest.approx(0.2833333, abs=1e-6)
    channel.transmit(5.0, {"a": bytes(100)}, positions)  # long idle: no wait any more
    channel.due(10.0)
    assert counters.delay_sum_s == pytest.approx(2 * first + second, abs=1e-12)


def test_a_backed_up_queue_reports_no_more_bits_a_second_than_the_link_carries() -> None:
    settings = LinkSettings(preset="ideal", bit_rate_bps=1000.0)
    channel = AcousticChannel(settings, D_C, seed=0)
    channel.transmit(0.01, {"a": [bytes(10)] * 4}, {"a": at(0.0), "b": at(5.0)})  # air until 0.33 s
    row = channel.link_summary()["a->b"]
    assert row["bits_on_air"] == 4 * settings.resolve().packet_bits(10)
    assert row["bits_per_s"] == pytest.approx(row["bits_on_air"] / (0.01 + 4 * 0.08))
    assert row["bits_per_s"] <= row["capacity_bps"]


@pytest.mark.parametrize(("limit", "delivered", "dropped"), [(None, 4, 0), (2, 3, 1), (1, 2, 2), (0, 1, 3)])
def test_a_bounded_transmit_queue_drops_what_it_cannot_hold(
    limit: int | None, delivered: int, dropped: int
) -> None:
    settings = LinkSettings(preset="ideal", bit_rate_bps=1000.0, tx_queue_limit=limit)
    channel = AcousticChannel(settings, D_C, seed=0)
    positions = {"a": at(0.0), "b": at(5.0), "c": at(50.0)}
    channel.transmit(0.0, {"a": [bytes(10)] * 4}, positions)  # 0.08 s of air each
    channel.due(1.0)
    assert channel.counters["a->b"].delivered == delivered
    assert channel.counters["a->b"].dropped_queue == dropped
    # the packet never left the sender: out-of-range c counts it as a queue drop too
    assert channel.counters["a->c"].dropped_queue == dropped
    assert channel.counters["a->c"].dropped_range == 4 - dropped
    assert channel.counters["a->b"].delay_max_s == pytest.approx(0.08 * delivered)
    # only what left the sender was on the air: never more bits a second than the link's rate
    assert channel.counters["a->b"].bits_on_air == (4 - dropped) * settings.resolve().packet_bits(10)
    assert channel.counters["a->b"].frames_sent == 4  # offered, as ``sent``
    channel.transmit(1.0, {"a": bytes(10)}, positions)  # the queue has drained
    channel.due(2.0)
    assert channel.counters["a->b"].delivered == delivered + 1


def test_lockstep_rule_arrival_in_the_next_interval_is_returned_at_the_next_step() -> None:
    dt = 0.1
    # a latency of exactly one step: what is sent at t_k is due at t_{k+1}, not at t_k
    channel = AcousticChannel(LinkSettings(fixed_latency_s=dt), D_C, seed=0)
    positions = {"a": at(0.0), "b": at(5.0)}
    seen = []
    for k in range(5):
        inbox = channel.deliver({"a": f"step {k}".encode()}, positions, t=k * dt)
        seen.append([payload.decode() for _, payload in inbox["b"]])
    assert seen == [[], ["step 0"], ["step 1"], ["step 2"], ["step 3"]]
    # the modem's 0.2467 s lies in (0.2, 0.3]: sent at step 0, returned at step 3
    modem = AcousticChannel(quiet_modem(), D_C, seed=0)
    arrivals = []
    for k in range(6):
        sent = {"a": bytes(100)} if k == 0 else {}
        if modem.deliver(sent, {"a": at(0.0), "b": at(15.0)}, t=k * dt)["b"]:
            arrivals.append(k)
    assert arrivals == [3]


# ---- due() -----------------------------------------------------------------------------------
def test_due_returns_arrivals_in_time_order_and_only_those_arrived() -> None:
    channel = AcousticChannel(LinkSettings(sound_speed_m_s=1500.0), D_C, seed=0)
    positions = {"r": at(0.0), "b": at(15.0), "c": at(3.0), "d": at(-9.0), "y": at(6.0), "x": at(-6.0)}
    channel.transmit(0.0, {s: s.encode() for s in ("b", "c", "d", "y", "x")}, positions)
    # arrivals: c at 2 ms, x and y at 4 ms, d at 6 ms, b at 10 ms
    assert [s for s, _ in channel.due(0.0019)["r"]] == []
    assert [s for s, _ in channel.due(0.003)["r"]] == ["c"]
    assert [s for s, _ in channel.due(0.02)["r"]] == ["x", "y", "d", "b"]  # x and y tie: by sender id
    assert channel.due(1.0)["r"] == []
    assert channel.counters["b->r"].delay_max_s == pytest.approx(0.01, abs=1e-15)


def test_same_arrival_from_one_sender_keeps_schedule_order() -> None:
    channel = IdealChannel(D_C)
    inbox = channel.deliver({"a": [b"1", b"2", b"3"]}, {"a": at(0.0), "b": at(1.0)})
    assert inbox["b"] == [("a", b"1"), ("a", b"2"), ("a", b"3")]


def test_every_receiver_ever_seen_has_an_entry() -> None:
    channel = IdealChannel(D_C)
    channel.deliver({}, {"a": at(0.0), "b": at(1.0), "c": at(2.0)})
    inbox = channel.deliver({"a": b"x"}, {"a": at(0.0), "b": at(1.0)})
    assert inbox == {"a": [], "b": [("a", b"x")], "c": []}


# ---- loss ------------------------------------------------------------------------------------
def within(observed: float, p: float, n: int, sigmas: float = 4.0) -> bool:
    """Whether a binomial rate observed over n trials is within ``sigmas`` standard errors of p."""
    return abs(observed - p) <= sigmas * math.sqrt(p * (1.0 - p) / n)


def test_distance_loss_matches_the_law_at_half_range_and_at_range() -> None:
    n = 5000
    channel = AcousticChannel(LinkSettings(loss_at_range=0.3, loss_exponent=2.0), D_C, seed=11)
    positions = {"a": at(0.0), "half": at(D_C / 2), "edge": at(D_C)}
    for _ in range(n):
        channel.deliver({"a": b"x"}, positions)
    for receiver, p in (("half", 0.3 * 0.5**2), ("edge", 0.3)):  # 0.075 and 0.3
        counters = channel.counters[f"a->{receiver}"]
        assert counters.sent == n and counters.delivered + counters.dropped_loss == n
        assert within(counters.dropped_loss / n, p, n), (receiver, counters.dropped_loss / n, p)


def loss_runs(losses: list[bool]) -> list[int]:
    runs, length = [], 0
    for lost in losses:
        if lost:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    return runs + ([length] if length else [])


def lost_sequence(settings: LinkSettings, n: int, seed: int) -> list[bool]:
    channel = AcousticChannel(settings, D_C, seed=seed)
    positions = {"a": at(0.0), "b": at(D_C)}
    return [not channel.deliver({"a": b"x"}, positions)["b"] for _ in range(n)]


def test_gilbert_elliott_losses_come_in_bursts_of_mean_length_one_over_p_bad_to_good() -> None:
    n = 12000
    ge = GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.2, loss_in_bad=1.0, loss_in_good=0.0)
    bursty = lost_sequence(LinkSettings(gilbert_elliott=ge), n, seed=5)
    runs = loss_runs(bursty)
    # bad-state sojourns are geometric, mean 1/0.2 = 5 packets, variance (1 − 0.2)/0.2² = 20;
    # about n·0.2/5 ≈ 480 runs, so the standard error of the mean is ≈ 0.2 packets
    assert abs(np.mean(runs) - 5.0) < 1.0, np.mean(runs)
    assert abs(sum(bursty) / n - 0.05 / (0.05 + 0.2)) < 0.04  # stationary bad fraction 0.2
    # independent losses at the same mean rate: runs of mean 1/(1 − 0.2) = 1.25
    independent = lost_sequence(LinkSettings(loss_at_range=0.2), n, seed=5)
    assert abs(np.mean(loss_runs(independent)) - 1.25) < 0.15
    assert within(sum(independent) / n, 0.2, n)


def test_acoustic_loss_rate_follows_the_snr_derived_per() -> None:
    # the SNR budget of the acoustic preset only bites at kilometres: stretch the range gate
    channel = AcousticChannel(LinkSettings(preset="acoustic"), 10_000.0, seed=2)
    n, payload = 1500, bytes(174)
    distances = {"near": 1000.0, "mid": 4500.0, "far": 6000.0}
    positions = {"a": at(0.0), **{name: at(d) for name, d in distances.items()}}
    for k in range(n):
        channel.transmit(float(k), {"a": payload}, positions)  # 1 s apart: the queue stays empty
    channel.due(float(n + 10))
    per = {name: channel.static_loss_probability(d, len(payload)) for name, d in distances.items()}
    assert per["near"] < 1e-9 and 0.2 < per["mid"] < 0.6 and per["far"] > 0.999
    for name in distances:
        counters = channel.counters[f"a->{name}"]
        assert counters.delivered + counters.dropped_loss == n
        rate = counters.dropped_loss / n
        assert within(rate, per[name], n) or abs(rate - per[name]) < 1e-3, (name, rate, per[name])
    # and at the paper's 20 m the same budget leaves no SNR loss at all
    assert channel.static_loss_probability(D_C, len(payload)) < 1e-12


# ---- physics ---------------------------------------------------------------------------------
def test_thorp_absorption_by_hand() -> None:
    # 0.11·100/101 + 44·100/4200 + 2.75e-4·100 + 0.003 = 0.108911 + 1.047619 + 0.0275 + 0.003
    assert acoustics.thorp_absorption_db_per_km(10.0) == pytest.approx(1.187030, abs=1e-6)
    assert acoustics.thorp_absorption_db_per_km(10.0) == pytest.approx(1.2, abs=0.02)
    # 0.11·0.5 + 44/4101 + 2.75e-4 + 0.003
    assert acoustics.thorp_absorption_db_per_km(1.0) == pytest.approx(0.069004, abs=1e-6)


def test_transmission_loss_by_hand() -> None:
    # 10·1.5·log10(1000) + 1 km · 1.187030 dB/km
    assert acoustics.transmission_loss_db(1000.0, 10.0, 1.5) == pytest.approx(46.187030, abs=1e-6)
    assert acoustics.transmission_loss_db(100.0, 10.0, 2.0) == pytest.approx(40.118703, abs=1e-6)
    assert acoustics.transmission_loss_db(0.2, 10.0) == acoustics.transmission_loss_db(1.0, 10.0)


def test_noise_components_by_hand() -> None:
    levels = acoustics.noise_components_db(10.0, shipping=0.5, wind_m_s=0.0)
    assert levels["turbulence"] == pytest.approx(17.0 - 30.0, abs=1e-9)
    assert levels["shipping"] == pytest.approx(40.0 + 26.0 - 60.078056, abs=1e-5)  # 60·log10(10.03)
    assert levels["wind"] == pytest.approx(50.0 + 20.0 - 40.681334, abs=1e-5)  # 40·log10(10.4)
    assert levels["thermal"] == pytest.approx(-15.0 + 20.0, abs=1e-9)
    # 10·log10(10^-1.3 + 10^0.5922 + 10^2.9319 + 10^0.5): the wind term dominates
    assert acoustics.noise_psd_db(10.0, 0.5, 0.0) == pytest.approx(29.3547, abs=1e-3)
    assert acoustics.noise_psd_db(10.0, 0.5, 10.0) > acoustics.noise_psd_db(10.0, 0.5, 0.0)
    assert acoustics.noise_psd_db(0.1, 1.0, 0.0) > acoustics.noise_psd_db(0.1, 0.0, 0.0)


def test_bpsk_ber_and_per_by_hand() -> None:
    assert acoustics.ber_bpsk(0.0) == pytest.approx(0.5 * math.erfc(1.0), rel=1e-12)  # 0.078650
    assert acoustics.ber_bpsk(9.6) == pytest.approx(1.0e-5, rel=0.05)  # the textbook 1e-5 at 9.6 dB
    assert acoustics.per_from_ber(1e-4, 1000) == pytest.approx(1.0 - 0.9999**1000, rel=1e-9)  # 0.0952
    assert acoustics.per_from_ber(1e-15, 8) == pytest.approx(8e-15, rel=1e-6)  # no cancellation
    assert acoustics.eb_n0_db(10.0, 16000.0, 9600.0) == pytest.approx(10.0 + 10 * math.log10(16000 / 9600))
    # A budget far beyond any modem's has no bit errors, and no overflow on the way
    assert acoustics.ber_bpsk(1e6) == 0.0 and acoustics.per_from_snr(1e6, 1392, 16000.0, 9600.0) == 0.0
    assert acoustics.ber_bpsk(acoustics.BER_FREE_EB_N0_DB) < 1e-300


def test_snr_falls_and_per_rises_with_distance() -> None:
    snr = LinkSettings(preset="acoustic").resolve().snr
    assert snr is not None
    distances = [10.0, 20.0, 100.0, 1000.0, 3000.0, 4000.0, 4500.0, 5000.0, 6000.0]
    levels = [
        acoustics.snr_db(
            d,
            source_level_db=snr.source_level_db,
            f_khz=snr.frequency_khz,
            bandwidth_hz=snr.bandwidth_hz,
            spreading_factor=snr.spreading_factor,
            shipping=snr.shipping,
            wind_m_s=snr.wind_m_s,
        )
        for d in distances
    ]
    pers = [acoustics.per_from_snr(level, 1904, snr.bandwidth_hz, 9600.0) for level in levels]
    assert all(a > b for a, b in zip(levels, levels[1:], strict=False))
    assert all(a <= b for a, b in zip(pers, pers[1:], strict=False))
    assert pers[0] == 0.0 and pers[-1] > 0.999 and 0.0 < pers[6] < 1.0
    # at 20 m: 170 − 15·log10(20) − 0.02·6.527 − N(26 kHz) − 10·log10(16000) ≈ 70 dB
    assert levels[1] == pytest.approx(70.09, abs=0.05)


# ---- determinism -----------------------------------------------------------------------------
def run_sequence(seed: int, reverse: bool) -> list[tuple[int, str, str, bytes]]:
    settings = LinkSettings(preset="modem", gilbert_elliott=GilbertElliott(p_good_to_bad=0.1))
    channel = AcousticChannel(settings, D_C, seed=seed)
    ids = ["auv1", "auv2", "auv3"]
    out = []
    for k in range(150):
        t = 0.1 * k
        positions = {vid: at(8.0 * i + 3.0 * math.sin(0.05 * k + i)) for i, vid in enumerate(ids)}
        sent = {vid: f"{vid}:{k}".encode() for vid in ids}
        if reverse:
            positions = dict(reversed(list(positions.items())))
            sent = dict(reversed(list(sent.items())))
        inbox = channel.deliver(sent, positions, t=t)
        for receiver in sorted(inbox):
            out.extend((k, receiver, sender, payload) for sender, payload in inbox[receiver])
    return out


def test_same_seed_same_deliveries_whatever_the_dict_order_and_another_seed_differs() -> None:
    first = run_sequence(seed=1, reverse=False)
    assert len(first) > 50
    assert run_sequence(seed=1, reverse=True) == first
    assert run_sequence(seed=2, reverse=False) != first


def test_counters_account_for_every_transmission() -> None:
    settings = LinkSettings(preset="modem")
    channel = AcousticChannel(settings, D_C, seed=4)
    positions = {"a": at(0.0), "b": at(12.0), "c": at(25.0)}
    for k in range(40):
        channel.deliver({"a": bytes(174), "b": bytes(174)}, positions, t=0.1 * k)
    channel.due(100.0)
    total = channel.totals()
    assert isinstance(total, LinkCounters) and total.sent == 4 * 40
    assert total.delivered + total.dropped_range + total.dropped_loss + total.dropped_queue == total.sent
    assert channel.counters["a->c"].dropped_range + channel.counters["a->c"].dropped_queue == 40
    assert total.dropped_queue > 0  # 0.2 s of air per broadcast against a 0.1 s step


def test_a_delayed_link_never_delivers_in_the_step_it_was_sent() -> None:
    """Two vehicles at one point on a propagation-only link: d/c = 0, but the packet still
    arrives MIN_DELAY_S after its sending, so due(t) is the same before and after transmit(t)
    (what lets the link emulator deliver a step ahead)."""
    channel = AcousticChannel(LinkSettings(preset="propagation"), range_m=10.0)
    here = np.array([1.0, 2.0, 3.0])
    assert channel.due(0.0) == {}
    channel.transmit(0.0, {"a": b"ping"}, {"a": here, "b": here.copy()})
    assert channel.due(0.0) == {"a": [], "b": []}
    assert channel.due(MIN_DELAY_S - TIME_TOLERANCE_S / 2) == {"a": [], "b": [("a", b"ping")]}
    assert channel.counters["a->b"].delay_max_s == pytest.approx(MIN_DELAY_S)
