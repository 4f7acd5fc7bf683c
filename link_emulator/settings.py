"""The link settings: which acoustic link the channel emulates, as a mission-file section.

This module owns the schema of the ``link`` section of a mission (``LinkSettings``, with its
nested ``GilbertElliott``), the presets, and their resolution into the effective numbers the
channel uses (``LinkSettings.resolve() -> ResolvedLink``).

The three modem presets (``m64``, ``micromodem_fsk``, ``micromodem_psk``) take their rate and
frame size from the makers' published specifications (sources at ``PRESETS``); they also switch
on what such a modem implies: the compact acoustic codec (``swarm.wire.acoustic``), a shared,
half-duplex medium with collisions, and a TDMA MAC (``link_emulator.mac``).

How a preset and explicit fields combine: every preset-dependent field defaults to ``None``,
which means "the preset's value" (the table ``PRESETS``); a field given explicitly overrides the
preset. So ``{preset: modem, jitter_s: 0}`` is the modem with its jitter switched off, and
``{preset: ideal, fixed_latency_s: 0.5}`` is an instant, lossless link with half a second of
latency. A field left at ``None`` stays ``None`` in a model dump, so a dumped mission reloads to
the same link. The SNR fields (``frequency_khz`` … ``bandwidth_hz``) are used only by the
``acoustic`` preset; setting one under another preset is rejected rather than silently ignored.

All times [s], distances [m], rates [bit/s], levels [dB] as documented per field.

Deliberately not modelled: multipath and Doppler (loss models stand in for their effect on
delivery). Collisions and half-duplex blanking are modelled with ``shared_medium`` (on under the
modem presets, off under the others, whose medium stays perfect: simultaneous transmissions
never collide and a transmitting vehicle still receives).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from swarm.strict import Strict

Probability = Annotated[float, Field(ge=0.0, le=1.0)]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
MIN_FREQUENCY_KHZ = 0.1
MAX_FREQUENCY_KHZ = 1000.0
"""The carrier frequencies [kHz] the link budget accepts: Thorp's absorption is stated for a few
hundred hertz and up, and acoustic modems work from about 1 kHz to a few hundred kHz."""
MAX_SOURCE_LEVEL_DB = 250.0
"""The highest source level [dB re 1 µPa @ 1 m] accepted: well above any acoustic modem (about
160-200) or other man-made source, so a larger number is a typing error, not a louder modem."""

Preset = Literal["ideal", "propagation", "modem", "acoustic", "m64", "micromodem_fsk", "micromodem_psk"]
Codec = Literal["msgpack", "acoustic"]
Mac = Literal["none", "tdma", "aloha"]


class GilbertElliott(Strict):
    """Two-state (good/bad) Markov loss per directed link, stepped once per packet offered on it
    within range (Gilbert 1960; Elliott 1963). It models bursts of loss (a vehicle's hull or a
    thruster wake shadowing the link for a while) that independent losses cannot.

    The defaults are illustrative, not measured: bursts of 1/p_bad_to_good = 4 packets on average
    (0.4 s at the 10 Hz broadcast rate), the link bad p_gb/(p_gb + p_bg) ≈ 3.8 % of packets.
    """

    p_good_to_bad: Probability = 0.01
    """Probability per packet of going from the good to the bad state [-]."""
    p_bad_to_good: Probability = 0.25
    """Probability per packet of going from the bad to the good state [-]; mean burst 1/this packets."""
    loss_in_bad: Probability = 1.0
    """Loss probability of a packet sent in the bad state [-] (1: the classic Gilbert model)."""
    loss_in_good: Probability = 0.0
    """Loss probability of a packet sent in the good state [-]."""


_PERFECT_MEDIUM: dict[str, Any] = {
    "codec": "msgpack",
    "frame_bytes": None,
    "slot_frames": 1,
    "mac": "none",
    "shared_medium": False,
    "formation_ahead": 0,
    "formation_briefing": 0,
}
"""The medium of the presets from before the modem presets: the runtime's msgpack broadcast as one
packet of its own length, no MAC, no collisions, no half-duplex blanking; formation vectors
relayed as they apply (a leader state every step makes them early enough)."""


def _modem_preset(bit_rate_bps: float, frame_bytes: int, slot_frames: int) -> dict[str, Any]:
    """A modem preset from its published rate and frame size: the acoustic codec in fixed frames,
    TDMA, collisions and half duplex. No framing bits on top (the rates are payload rates);
    latency and jitter are the ``modem`` preset's, and loss within d_c is left at zero: neither
    is a published figure of these modems."""
    return {
        "sound_speed_m_s": 1500.0,
        "bit_rate_bps": bit_rate_bps,
        "header_bits": 0,
        "fixed_latency_s": 0.1,
        "jitter_s": 0.05,
        "loss_at_range": 0.0,
        "loss_exponent": 2.0,
        "tx_queue_limit": 1,
        "codec": "acoustic",
        "frame_bytes": frame_bytes,
        "slot_frames": slot_frames,
        "mac": "tdma",
        "shared_medium": True,
        # A relay hop takes a TDMA cycle (1-10 s): the formation schedule's next two segments per
        # follower are relayed ahead of their start, so that a switch is on time down the chain.
        "formation_ahead": 2,
        # The vector each follower starts with, told at the surface: the first relayed one would
        # arrive a hop or two (10-30 s) into the mission.
        "formation_briefing": 1,
    }


PRESETS: dict[str, dict[str, Any]] = {
    # The paper's proximity graph E(t) (eq. 3): instant, lossless within d_c, nothing beyond.
    "ideal": {
        "sound_speed_m_s": None,
        "bit_rate_bps": None,
        "header_bits": 0,
        "fixed_latency_s": 0.0,
        "jitter_s": 0.0,
        "loss_at_range": 0.0,
        "loss_exponent": 2.0,
        "tx_queue_limit": None,
        **_PERFECT_MEDIUM,
    },
    # The physical lower bound of an acoustic link: lossless within d_c, no air time, but sound
    # takes d / 1500 s to arrive. In lockstep a message sent at t_k is therefore read at t_{k+1}.
    "propagation": {
        "sound_speed_m_s": 1500.0,
        "bit_rate_bps": None,
        "header_bits": 0,
        "fixed_latency_s": 0.0,
        "jitter_s": 0.0,
        "loss_at_range": 0.0,
        "loss_exponent": 2.0,
        "tx_queue_limit": None,
        **_PERFECT_MEDIUM,
    },
    # A medium-range acoustic modem of the 9-34 kHz class (e.g. Teledyne Benthos ATM-900 series,
    # up to 15 360 bit/s; EvoLogics S2C 18/34, up to 13.9 kbit/s, by their makers' figures): a
    # mid-setting 9600 bit/s, reached in benign channels only. Loss rises to 20 % at d_c: a
    # modelling choice in the range reported for short shallow-water links, not a measurement.
    "modem": {
        "sound_speed_m_s": 1500.0,
        "bit_rate_bps": 9600.0,
        "header_bits": 512,
        "fixed_latency_s": 0.1,
        "jitter_s": 0.05,
        "loss_at_range": 0.2,
        "loss_exponent": 2.0,
        "tx_queue_limit": 1,
        **_PERFECT_MEDIUM,
    },
    # The same modem, its loss from a link budget (SNR) instead of the distance law.
    "acoustic": {
        "sound_speed_m_s": 1500.0,
        "bit_rate_bps": 9600.0,
        "header_bits": 512,
        "fixed_latency_s": 0.1,
        "jitter_s": 0.05,
        "loss_at_range": 0.0,
        "loss_exponent": 2.0,
        "tx_queue_limit": 1,
        "frequency_khz": 26.0,
        "source_level_db": 170.0,
        "spreading_factor": 1.5,
        "wind_m_s": 5.0,
        "shipping": 0.5,
        "bandwidth_hz": 16000.0,
        "per_curve": "bpsk_uncoded",
        **_PERFECT_MEDIUM,
    },
    # Water Linked Modem-M64 (the modem sold for the BlueROV2), by its maker's documentation
    # (waterlinked.github.io, "Modem-M64" and its serial protocol): a half-duplex 64 bit/s link
    # carrying 8-byte packets, one a second. A 16-B state message takes two packets, so a TDMA
    # slot holds two.
    "m64": _modem_preset(bit_rate_bps=64.0, frame_bytes=8, slot_frames=2),
    # The WHOI Micro-Modem's robust rate (rate 0): 80 bit/s FSK, one 32-byte frame per packet
    # (Freitag et al., "The WHOI Micro-Modem: an acoustic communications and navigation system
    # for multiple platforms", OCEANS 2005, its table of packet rates).
    "micromodem_fsk": _modem_preset(bit_rate_bps=80.0, frame_bytes=32, slot_frames=1),
    # The Micro-Modem's fast PSK rate (rate 5): about 5.3 kbit/s in 256-byte frames (the same
    # source; WHOI's Micro-Modem page, acomms.whoi.edu, gives its rates as 80-5400 bit/s and
    # rate 5's burst rate as about 5000 bit/s); one frame a slot carries a state, the formation
    # and a plan.
    "micromodem_psk": _modem_preset(bit_rate_bps=5300.0, frame_bytes=256, slot_frames=1),
}
"""Preset → effective value of every preset-dependent field (reasons in ``LinkSettings``)."""

_SNR_FIELDS = (
    "frequency_khz",
    "source_level_db",
    "spreading_factor",
    "wind_m_s",
    "shipping",
    "bandwidth_hz",
    "per_curve",
)


@dataclass(frozen=True)
class SnrModel:
    """Effective link-budget numbers of the ``acoustic`` preset (see ``link_emulator.acoustics``)."""

    frequency_khz: float
    source_level_db: float
    spreading_factor: float
    wind_m_s: float
    shipping: float
    bandwidth_hz: float
    per_curve: Literal["bpsk_uncoded"]


@dataclass(frozen=True)
class ResolvedLink:
    """The effective numbers of a link: a preset with the explicit fields applied. ``None`` for
    ``sound_speed_m_s`` means instant propagation, for ``bit_rate_bps`` no air time, for
    ``tx_queue_limit`` an unbounded transmit queue, for ``snr`` no SNR-derived loss."""

    preset: Preset
    sound_speed_m_s: float | None
    bit_rate_bps: float | None
    header_bits: int
    fixed_latency_s: float
    jitter_s: float
    loss_at_range: float
    loss_exponent: float
    tx_queue_limit: int | None
    gilbert_elliott: GilbertElliott | None
    snr: SnrModel | None
    codec: Codec = "msgpack"
    frame_bytes: int | None = None
    """Payload of one modem frame [B]; a transmission is sent in whole frames, padded; None: one
    packet of the transmission's own length."""
    slot_frames: int = 1
    """Frames a vehicle may send in one transmission (one TDMA slot)."""
    mac: Mac = "none"
    shared_medium: bool = False
    guard_s: float | None = None
    """TDMA guard time [s]; None: d_c / sound speed (``link_emulator.mac``)."""
    formation_repeats: int = 3
    formation_ahead: int = 0
    """Upcoming formation segments relayed per follower ahead of their start (``agents.knowledge``)."""
    formation_briefing: int = 0
    """Formation entries per follower told to every vehicle before the mission clock starts; when
    > 0, every vehicle is also told where the others start (their CBF spheres until first heard)."""

    @property
    def transmission_bytes(self) -> int | None:
        """The most one transmission may carry [B]: ``slot_frames`` frames; None without frames."""
        return None if self.frame_bytes is None else self.slot_frames * self.frame_bytes

    def frames(self, payload_bytes: int) -> int:
        """Modem frames a payload of ``payload_bytes`` [B] takes (1 without fixed frames)."""
        if self.frame_bytes is None:
            return 1
        return max(1, -(-payload_bytes // self.frame_bytes))

    @property
    def has_delay(self) -> bool:
        """Whether any packet can arrive later than it was sent."""
        return (
            self.sound_speed_m_s is not None
            or self.bit_rate_bps is not None
            or self.fixed_latency_s > 0.0
            or self.jitter_s > 0.0
        )

    def packet_bits(self, payload_bytes: int) -> int:
        """Bits on the air for a payload of ``payload_bytes`` [B]: payload plus framing [bit]; with
        fixed frames, every frame full (padded) and with its own framing bits."""
        if self.frame_bytes is None:
            return 8 * payload_bytes + self.header_bits
        return self.frames(payload_bytes) * (8 * self.frame_bytes + self.header_bits)

    def air_time_s(self, payload_bytes: int) -> float:
        """Time the transmitter is busy sending one packet [s]; 0 without a bit rate."""
        if self.bit_rate_bps is None:
            return 0.0
        return self.packet_bits(payload_bytes) / self.bit_rate_bps

    def propagation_s(self, distance_m: float) -> float:
        """Acoustic travel time over ``distance_m`` [s]; 0 with instant propagation."""
        if self.sound_speed_m_s is None:
            return 0.0
        return distance_m / self.sound_speed_m_s

    def distance_loss(self, distance_m: float, range_m: float) -> float:
        """p(d) = loss_at_range·(d/d_c)^loss_exponent, for 0 ≤ d ≤ d_c [-]."""
        if self.loss_at_range == 0.0:
            return 0.0
        return min(1.0, self.loss_at_range * (distance_m / range_m) ** self.loss_exponent)


class LinkSettings(Strict):
    """The acoustic link between vehicles (mission section ``link``). ``None`` on a field means
    "the preset's value" (``PRESETS``); an explicit value overrides the preset."""

    preset: Preset = "ideal"
    """``ideal``: the paper's proximity graph (eq. 3), instant and lossless within d_c, nothing
    beyond; the default, so a mission without a ``link`` section runs the paper's assumption.
    ``propagation``: lossless, no air time, sound's travel time d/c only.
    ``modem``: a 9600 bit/s acoustic modem with framing, latency, jitter, a bounded transmit queue
    and a loss rising with distance. ``acoustic``: the same modem, its packet error rate from the
    SNR of a link budget (Thorp absorption, practical spreading, Wenz/Stojanovic noise).
    ``m64``: Water Linked Modem-M64, 64 bit/s in 8-B packets; ``micromodem_fsk``: WHOI
    Micro-Modem rate 0, 80 bit/s FSK in 32-B frames; ``micromodem_psk``: its rate 5, about
    5.3 kbit/s PSK in 256-B frames. These three send the acoustic codec's messages over TDMA on a
    shared, half-duplex medium (sources in ``PRESETS`` and docs/link-model.md)."""

    # ---- timing ---------------------------------------------------------------------------
    sound_speed_m_s: PositiveFloat | None = None
    """Speed of sound c [m/s]; the propagation delay is d/c. None → preset's: ideal instant;
    modem/acoustic 1500, a nominal sea-water value (1450-1540 over usual temperature, salinity
    and depth; the spread changes a 20 m delay by under 1 ms)."""
    bit_rate_bps: PositiveFloat | None = None
    """Gross bit rate R [bit/s]; air time = (8·payload + header_bits)/R. None → preset's: ideal no
    air time; modem/acoustic 9600 (see ``PRESETS``). A 174-B state broadcast then takes ~0.2 s on the
    air and a 424-B one with two formation entries ~0.4 s: more than the 0.1 s control step."""
    header_bits: Annotated[int, Field(ge=0)] | None = None
    """Framing overhead per packet [bit]: acquisition preamble, header, CRC. None → preset's:
    ideal 0; modem/acoustic 512 (≈ 53 ms at 9600 bit/s, the order of a modem's preamble)."""
    fixed_latency_s: NonNegativeFloat | None = None
    """Constant per-packet delay on top of air and travel time [s]: modem processing, serial
    interface, decoding. None → preset's: ideal 0; modem/acoustic 0.1 (commercial modems add tens
    to a few hundred milliseconds)."""
    jitter_s: NonNegativeFloat | None = None
    """Extra delay drawn uniformly in [0, jitter_s] per packet and receiver [s]. None → preset's:
    ideal 0; modem/acoustic 0.05 (half the fixed latency: processing times vary). Jitter larger
    than the spacing of a sender's packets can reorder them; agents drop out-of-order messages."""
    tx_queue_limit: Annotated[int, Field(ge=0)] | None = None
    """How many packets may wait behind the one on the air [packets]; a newer one offered to a full
    queue is dropped at the sender (``dropped_queue``). 0: send only when idle. None → preset's:
    ideal unbounded (no air time, never waits); modem/acoustic 1, a one-packet transmit buffer.
    Bounded because the broadcasts exceed 9600 bit/s at the 10 Hz control rate: an unbounded
    queue would grow the delay by every step's excess, without limit."""

    # ---- loss -----------------------------------------------------------------------------
    loss_at_range: Probability | None = None
    """Loss probability at d = d_c [-]; p(d) = loss_at_range·(d/d_c)^loss_exponent for d ≤ d_c.
    None → preset's: ideal 0; modem 0.2 (a link at the edge of its range loses one packet in
    five: a modelling choice, not a measurement); acoustic 0 (its loss comes from the SNR; an
    explicit value adds this law as an independent loss)."""
    loss_exponent: PositiveFloat | None = None
    """Exponent of the distance law p(d) [-]. None → preset's: 2 (the loss grows with the square
    of distance, as the received power falls; p(d_c/2) = p(d_c)/4)."""
    gilbert_elliott: GilbertElliott | None = None
    """Bursty loss per directed link, independent of (and combined with) the other loss laws;
    None: off under every preset (burst statistics are site-specific: opt in with numbers)."""

    # ---- link budget (acoustic preset only) -------------------------------------------------
    frequency_khz: Annotated[float, Field(ge=MIN_FREQUENCY_KHZ, le=MAX_FREQUENCY_KHZ)] | None = None
    """Carrier (band-centre) frequency f [kHz], 0.1 to 1000 (where Thorp's absorption and the
    noise model are used; ``link_emulator.acoustics``). None → 26, the centre of an 18-34 kHz band."""
    source_level_db: Annotated[float, Field(ge=0.0, le=MAX_SOURCE_LEVEL_DB)] | None = None
    """Source level SL [dB re 1 µPa @ 1 m], 0 to 250. None → 170, at the low end of what medium-range
    modems can be set to (roughly 160-185). With the other defaults the SNR is ≈ 70 dB at 20 m
    and a 174-B packet's PER passes 50 % near 4.5 km (≈ 3e-5 at 4 km): at the paper's d_c = 20 m
    the budget leaves PER ≈ 0 and the range gate decides."""
    spreading_factor: Annotated[float, Field(ge=1.0, le=2.0)] | None = None
    """k in TL = 10·k·log10(d) [-]: 1 cylindrical, 2 spherical. None → 1.5, "practical spreading"
    (Stojanovic 2007)."""
    wind_m_s: NonNegativeFloat | None = None
    """Wind speed w at the surface, for the wind-driven noise [m/s]. None → 5, a moderate breeze."""
    shipping: Probability | None = None
    """Shipping activity s, 0 (none) to 1 (heavy) [-]. None → 0.5, moderate (Stojanovic's example)."""
    bandwidth_hz: PositiveFloat | None = None
    """Receiver bandwidth B [Hz]; noise power = N(f)·B. None → 16 000, the 18-34 kHz band."""
    per_curve: Literal["bpsk_uncoded"] | None = None
    """Packet error rate from SNR. ``bpsk_uncoded``: BER = ½·erfc(√(Eb/N0)) with
    Eb/N0 = SNR·B/R, PER = 1 − (1 − BER)^bits over payload and header bits. None → bpsk_uncoded."""

    # ---- the medium: codec, frames, MAC, collisions -----------------------------------------
    codec: Codec | None = None
    """What crosses the acoustic channel. ``msgpack``: the runtime's own broadcast (174-424 B);
    ``acoustic``: the quantized, bit-packed messages of ``swarm.wire.acoustic`` (a 16-B state,
    formation entries when they change, a quantized plan). None → preset's: modem presets
    acoustic, the others msgpack."""
    frame_bytes: Annotated[int, Field(ge=1, le=4096)] | None = None
    """Payload of one modem frame [B]; a transmission is sent in whole frames, each padded full and
    with ``header_bits`` of its own. None → preset's: m64 8, micromodem_fsk 32, micromodem_psk
    256; the others none (a packet of the message's own length)."""
    slot_frames: Annotated[int, Field(ge=1, le=64)] | None = None
    """Frames one transmission (one TDMA slot) may carry [frames]. None → preset's: m64 2 (a 16-B
    state in two 8-B packets), the others 1."""
    mac: Mac | None = None
    """Who may transmit when. ``none``: every vehicle at each of its broadcasts;
    ``tdma``: one slot per vehicle (odd places in the chain first, then even: a vehicle's slot
    never directly follows its leader's), slot = slot_frames·frame air time + guard;
    ``aloha``: once per TDMA cycle (the same load) at a random instant, no coordination (for
    comparison). None → preset's: modem presets tdma, the others none."""
    shared_medium: bool | None = None
    """One acoustic medium for all: a vehicle that is transmitting receives nothing
    (half duplex), and two receptions that overlap at a receiver are both lost (collision, no
    capture). None → preset's: modem presets true, the others false (a perfect medium)."""
    guard_s: NonNegativeFloat | None = None
    """TDMA guard time after each slot [s]. None → d_c / sound speed: a frame sent at a slot's
    start has reached every vehicle within d_c before the next slot begins."""
    formation_repeats: Annotated[int, Field(ge=1, le=15)] = 3
    """With the acoustic codec: how many transmissions carry a changed formation entry
    (repetition against loss; the repeats ride where they fit beside the state, so on the M64,
    whose slot holds a state or an entry, an entry is sent once) [transmissions]."""
    formation_ahead: Annotated[int, Field(ge=0, le=4)] | None = None
    """How many upcoming formation segments per follower the chain relays ahead of their start
    (each applies from its own start time, as the receiver's clock reaches it; at most 400
    control steps ahead, 40 s at 10 Hz) [segments]. 0: each vector is
    relayed only once it applies, and a switch reaches a follower a relay latency late per
    hop. None → preset's: modem presets 2, the others 0."""
    formation_briefing: Annotated[int, Field(ge=0, le=16)] | None = None
    """A surface briefing: every vehicle is told, before the mission clock starts, the first this
    many entries of each follower's formation schedule (the vector in force at t = 0, then the
    next segments), as the head is told its reference; the rest comes down the chain
    [entries]. None → preset's: modem presets 1 (the starting vector), the others 0."""

    @model_validator(mode="after")
    def _medium_is_consistent(self) -> LinkSettings:
        link = self.resolve()
        if link.mac != "none" and (link.bit_rate_bps is None or link.frame_bytes is None):
            raise ValueError(
                f"mac {link.mac!r} needs a bit rate and a frame size (bit_rate_bps, frame_bytes) to "
                "size its slots: set them, or mac: none"
            )
        if link.mac != "none" and link.sound_speed_m_s is None and self.guard_s is None:
            raise ValueError(f"mac {link.mac!r} needs sound_speed_m_s (or guard_s) for its guard time")
        return self

    @model_validator(mode="after")
    def _snr_fields_need_acoustic(self) -> LinkSettings:
        if self.preset != "acoustic":
            given = [name for name in _SNR_FIELDS if getattr(self, name) is not None]
            if given:
                raise ValueError(
                    f"{given} are used only by the 'acoustic' preset (this link's preset is "
                    f"{self.preset!r}): set preset: acoustic, or remove them"
                )
        return self

    def _value(self, name: str) -> Any:
        explicit = getattr(self, name)
        return PRESETS[self.preset][name] if explicit is None else explicit

    def resolve(self) -> ResolvedLink:
        """The effective numbers: the preset's, each replaced by the explicit field if given."""
        snr = None
        if self.preset == "acoustic":
            snr = SnrModel(
                frequency_khz=float(self._value("frequency_khz")),
                source_level_db=float(self._value("source_level_db")),
                spreading_factor=float(self._value("spreading_factor")),
                wind_m_s=float(self._value("wind_m_s")),
                shipping=float(self._value("shipping")),
                bandwidth_hz=float(self._value("bandwidth_hz")),
                per_curve=self._value("per_curve"),
            )
        sound_speed = self._value("sound_speed_m_s")
        bit_rate = self._value("bit_rate_bps")
        queue = self._value("tx_queue_limit")
        return ResolvedLink(
            preset=self.preset,
            sound_speed_m_s=None if sound_speed is None else float(sound_speed),
            bit_rate_bps=None if bit_rate is None else float(bit_rate),
            header_bits=int(self._value("header_bits")),
            fixed_latency_s=float(self._value("fixed_latency_s")),
            jitter_s=float(self._value("jitter_s")),
            loss_at_range=float(self._value("loss_at_range")),
            loss_exponent=float(self._value("loss_exponent")),
            tx_queue_limit=None if queue is None else int(queue),
            gilbert_elliott=self.gilbert_elliott,
            snr=snr,
            codec=self._value("codec"),
            frame_bytes=self._value("frame_bytes"),
            slot_frames=int(self._value("slot_frames")),
            mac=self._value("mac"),
            shared_medium=bool(self._value("shared_medium")),
            guard_s=self.guard_s,
            formation_repeats=self.formation_repeats,
            formation_ahead=int(self._value("formation_ahead")),
            formation_briefing=int(self._value("formation_briefing")),
        )
