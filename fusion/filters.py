"""The project's one second-order Butterworth section (a biquad), designed as ``scipy.signal.butter`` designs it.

The default estimator low-passes the specific force with it, the vibration meter high-passes the
accelerometer with it. It is written out rather than imported from ``scipy.signal``: importing
``scipy.signal`` costs the gateway 0.9 s of start-up (three quarters of it) for a few lines of
arithmetic. ``tests/test_filters.py`` keeps scipy as the reference, coefficient for coefficient.
"""

from __future__ import annotations

import math

_SQRT2 = math.sqrt(2.0)
# the largest corner as a share of the sample rate the low-pass takes (Nyquist is 0.5)
_MAX_CORNER_SHARE = 0.45


def butterworth_section(corner_hz: float, sample_rate_hz: float,
                        highpass: bool = False) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """Second-order Butterworth low-pass (or high-pass) by the bilinear transform, pre-warped:
    ``(b0, b1, b2), (a1, a2)`` with a0 = 1."""
    k = math.tan(math.pi * corner_hz / sample_rate_hz)
    norm = 1.0 / (1.0 + _SQRT2 * k + k * k)
    a = (2.0 * (k * k - 1.0) * norm, (1.0 - _SQRT2 * k + k * k) * norm)
    if highpass:
        return (norm, -2.0 * norm, norm), a
    return (k * k * norm, 2.0 * k * k * norm, k * k * norm), a


def butterworth_lowpass(corner_hz: float, dt_s: float) -> tuple[float, float, float]:
    """``(b0, a1, a2)`` of the low-pass at ``corner_hz`` for samples ``dt_s`` apart (b1 = 2 b0, b2 = b0);
    a corner past 0.45 of the sample rate is taken at 0.45 (the design needs it below Nyquist)."""
    (b0, _, _), (a1, a2) = butterworth_section(min(corner_hz * dt_s, _MAX_CORNER_SHARE), 1.0)
    return b0, a1, a2
