"""Quality of the acquisition channel: THD+N of a recorded sine (docs/conventions.md §5, docs/calibration.md §5).

``THD+N = (P_total − P_fo) / P_fo`` from the power spectrum of
one channel. The report's listing uses a plain FFT and takes the
fundamental as the bins within 1 Hz of the peak; with a rectangular window
the sine's leakage outside that band counts as distortion, which overstates
THD+N by up to ~1 % of the fundamental's power. A Blackman-Harris window
keeps the fundamental inside a few bins (side lobes below −92 dB), and the
band is widened to that main lobe when the record is short. (The listing also
divides by the total power instead of P_fo; the definition is followed here.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Half-width of the fundamental's band: the report's 1 Hz, but at least the window's main lobe.
FUNDAMENTAL_HALF_BAND_HZ = 1.0
_WINDOW = "blackmanharris"
_MAIN_LOBE_HALF_BINS = 5


@dataclass(frozen=True)
class ThdnResult:
    thdn: float              # fraction, the report's unit (docs/conventions.md §5)
    test_freq_hz: float      # the fundamental found, power-weighted within its band
    half_band_hz: float      # the band counted as the fundamental, ± around it
    freqs_hz: np.ndarray     # one-sided spectrum
    power_v2: np.ndarray

    @property
    def thdn_db(self) -> float:
        return 10.0 * math.log10(self.thdn) if self.thdn > 0 else -math.inf


def thdn(volts: np.ndarray, rate_hz: float) -> ThdnResult:
    """THD+N of one channel holding a sine test signal sampled at ``rate_hz``."""
    from scipy import signal  # here, not at the top: a second to import, for this function alone

    volts = np.asarray(volts, dtype=float)
    if len(volts) < 64:
        raise ValueError(f"THD+N needs a longer recording ({len(volts)} samples; a few seconds is typical)")
    freqs, power = signal.periodogram(volts, fs=rate_hz, window=_WINDOW, detrend="constant", scaling="spectrum")
    half_band = max(FUNDAMENTAL_HALF_BAND_HZ, _MAIN_LOBE_HALF_BINS * rate_hz / len(volts))
    above_dc = freqs > half_band
    if not np.any(power[above_dc] > 0):
        raise ValueError("the channel is constant: no test signal in it")
    peak = freqs[above_dc][np.argmax(power[above_dc])]
    band = np.abs(freqs - peak) <= half_band
    fundamental = power[band].sum()
    total = power[freqs > 0].sum()
    test_freq = float(np.sum(freqs[band] * power[band]) / fundamental)
    return ThdnResult(float((total - fundamental) / fundamental), test_freq, half_band, freqs, power)


def rate_from_times(t_s: np.ndarray) -> float:
    """Sample rate from a recording's time stamps, Hz (the report's ``1/dt``)."""
    t_s = np.asarray(t_s, dtype=float)
    span = t_s[-1] - t_s[0]
    if len(t_s) < 2 or span <= 0:
        raise ValueError("the recording's time stamps do not advance: no sample rate in them")
    return (len(t_s) - 1) / span
