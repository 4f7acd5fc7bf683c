"""Underwater acoustic link budget: absorption, transmission loss, ambient noise, SNR, PER.

This module owns the physics behind the ``acoustic`` link preset, as pure scalar functions.
Frequencies f are in [kHz], distances in [m] unless named ``_km``, levels in [dB]: source level
re 1 µPa @ 1 m, noise power spectral density re 1 µPa²/Hz, losses and SNR in dB.

Sources (the standard narrow-band link budget, also the one of the ns-3 UAN module's default
propagation and noise models):

- Absorption: Thorp's formula in the dB/km form (f in kHz) given by Stojanovic (2007); valid
  above a few hundred Hz.
- Transmission loss: A(l, f) = l^k·a(f)^l (Stojanovic 2007), with the range in metres referred
  to the 1 m of the source level, and k = 1.5 "practical spreading".
- Ambient noise: the four-component empirical model given by Stojanovic (2007), which follows
  the Wenz curves (G. M. Wenz, "Acoustic ambient noise in the ocean: spectra and sources",
  JASA 34(12), 1962): turbulence, distant shipping, wind-driven surface agitation, thermal noise.
- M. Stojanovic, "On the relationship between capacity and distance in an underwater acoustic
  communication channel", ACM SIGMOBILE Mobile Computing and Communications Review 11(4), 2007.
- Bit errors: coherent BPSK over AWGN, BER = ½·erfc(√(Eb/N0)) (any digital-communications text,
  e.g. Proakis, "Digital Communications"); a packet fails if any bit fails,
  PER = 1 − (1 − BER)^bits (no coding, independent bit errors).

The SNR takes the noise spectral density at the carrier as flat across the band, as the
narrow-band budget does: SNR = SL − TL − NL − 10·log10(B).
"""

from __future__ import annotations

import math

MIN_DISTANCE_M = 1.0
"""Distances below this are taken as this [m]: the source level is referred to 1 m."""


def thorp_absorption_db_per_km(f_khz: float) -> float:
    """Absorption coefficient 10·log10 a(f) [dB/km] at f [kHz] (Thorp):
    0.11 f²/(1 + f²) + 44 f²/(4100 + f²) + 2.75e-4 f² + 0.003."""
    f2 = f_khz * f_khz
    return 0.11 * f2 / (1.0 + f2) + 44.0 * f2 / (4100.0 + f2) + 2.75e-4 * f2 + 0.003


def transmission_loss_db(distance_m: float, f_khz: float, spreading_factor: float = 1.5) -> float:
    """TL = 10·k·log10(d / 1 m) + (d / 1000 m)·a(f) [dB] over distance d [m] at f [kHz]."""
    d = max(distance_m, MIN_DISTANCE_M)
    return 10.0 * spreading_factor * math.log10(d) + (d / 1000.0) * thorp_absorption_db_per_km(f_khz)


def noise_components_db(f_khz: float, shipping: float = 0.5, wind_m_s: float = 0.0) -> dict[str, float]:
    """The four ambient-noise spectral densities at f [kHz] [dB re 1 µPa²/Hz]; shipping activity
    s in [0, 1], wind speed w [m/s] (Stojanovic 2007)."""
    log_f = math.log10(f_khz)
    return {
        "turbulence": 17.0 - 30.0 * log_f,
        "shipping": 40.0 + 20.0 * (shipping - 0.5) + 26.0 * log_f - 60.0 * math.log10(f_khz + 0.03),
        "wind": 50.0 + 7.5 * math.sqrt(wind_m_s) + 20.0 * log_f - 40.0 * math.log10(f_khz + 0.4),
        "thermal": -15.0 + 20.0 * log_f,
    }


def noise_psd_db(f_khz: float, shipping: float = 0.5, wind_m_s: float = 0.0) -> float:
    """Total ambient noise spectral density N(f) [dB re 1 µPa²/Hz]: the power sum of the four."""
    return 10.0 * math.log10(
        sum(10.0 ** (level / 10.0) for level in noise_components_db(f_khz, shipping, wind_m_s).values())
    )


def snr_db(
    distance_m: float,
    *,
    source_level_db: float,
    f_khz: float,
    bandwidth_hz: float,
    spreading_factor: float = 1.5,
    shipping: float = 0.5,
    wind_m_s: float = 0.0,
) -> float:
    """Signal-to-noise ratio in the band [dB]: SL − TL(d, f) − N(f) − 10·log10(B / 1 Hz)."""
    return (
        source_level_db
        - transmission_loss_db(distance_m, f_khz, spreading_factor)
        - noise_psd_db(f_khz, shipping, wind_m_s)
        - 10.0 * math.log10(bandwidth_hz)
    )


BER_FREE_EB_N0_DB = 30.0
"""Above this Eb/N0 [dB] the BPSK bit error rate is taken as 0: ½·erfc(√1000) is below 1e-300,
and 10^(Eb/N0 / 10) would overflow a float for the largest budgets."""


def ber_bpsk(eb_n0_db: float) -> float:
    """Bit error rate of coherent, uncoded BPSK over AWGN at Eb/N0 [dB]: ½·erfc(√(Eb/N0)) [-]."""
    if eb_n0_db > BER_FREE_EB_N0_DB:
        return 0.0
    return 0.5 * math.erfc(math.sqrt(10.0 ** (eb_n0_db / 10.0)))


def eb_n0_db(snr_in_band_db: float, bandwidth_hz: float, bit_rate_bps: float | None) -> float:
    """Energy per bit over noise density [dB] from the in-band SNR [dB]: Eb/N0 = SNR·B/R. With no
    bit rate (no air time modelled) R = B is assumed (one bit per second per hertz)."""
    if bit_rate_bps is None:
        return snr_in_band_db
    return snr_in_band_db + 10.0 * math.log10(bandwidth_hz / bit_rate_bps)


def per_from_ber(ber: float, n_bits: int) -> float:
    """Packet error rate [-] of ``n_bits`` independent bits, each wrong with probability ``ber``:
    1 − (1 − BER)^n, computed without cancellation for small BER."""
    if ber >= 1.0:
        return 1.0 if n_bits > 0 else 0.0
    return -math.expm1(n_bits * math.log1p(-ber))


def per_from_snr(
    snr_in_band_db: float, n_bits: int, bandwidth_hz: float, bit_rate_bps: float | None
) -> float:
    """Packet error rate [-] of an uncoded BPSK packet of ``n_bits`` [bit] at an in-band SNR [dB]."""
    return per_from_ber(ber_bpsk(eb_n0_db(snr_in_band_db, bandwidth_hz, bit_rate_bps)), n_bits)
