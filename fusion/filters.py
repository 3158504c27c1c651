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


class NedLowpass:
    """:func:`butterworth_lowpass` on a NED vector (transposed direct form II), whose memory can turn with the frame.

    The default estimator's low-passes of the specific force in NED: turning the state by each tilt correction
    makes the filter run as in the gyro's own frame (VQF's almost-inertial one), so a correction is not fed back
    through its lag. Scalar arithmetic: it runs once or twice per sample on the per-frame path.
    """

    def __init__(self) -> None:
        self.state = (0.0,) * 6     # z1 N, E, D, then z2 N, E, D (g)
        self._b0 = self._b0_2 = self._a1 = self._a2 = 0.0

    def design(self, corner_hz: float, dt_s: float) -> None:
        """The coefficients for samples ``dt_s`` apart; the state carries on."""
        self._b0, self._a1, self._a2 = butterworth_lowpass(corner_hz, dt_s)
        self._b0_2 = 2.0 * self._b0

    def settle(self, fn: float = 0.0, fe: float = 0.0, fd: float = -1.0) -> None:
        """The steady state for a constant input (g): by default 1 g straight up in NED, (0, 0, −1) g."""
        c1, c2 = 1.0 - self._b0, self._b0 - self._a2
        self.state = (c1 * fn, c1 * fe, c1 * fd, c2 * fn, c2 * fe, c2 * fd)

    def output(self, fn: float, fe: float) -> tuple[float, float]:
        """The north and east output a step on this input would give (g), without stepping."""
        b0, state = self._b0, self.state
        return b0 * fn + state[0], b0 * fe + state[1]

    def step(self, fn: float, fe: float, fd: float) -> tuple[float, float, float]:
        """One sample in (g), the low-passed vector out."""
        b0, b0_2, a1, a2 = self._b0, self._b0_2, self._a1, self._a2
        z1n, z1e, z1d, z2n, z2e, z2d = self.state
        ln = b0 * fn + z1n
        le = b0 * fe + z1e
        ld = b0 * fd + z1d
        self.state = (b0_2 * fn - a1 * ln + z2n, b0_2 * fe - a1 * le + z2e, b0_2 * fd - a1 * ld + z2d,
                      b0 * fn - a2 * ln, b0 * fe - a2 * le, b0 * fd - a2 * ld)
        return ln, le, ld

    def turn(self, turn_n: float, turn_e: float) -> None:
        """Turn the memory by the small NED rotation vector (turn_n, turn_e, 0) rad: v ← v + e × v."""
        n, e, d, n2, e2, d2 = self.state
        self.state = (n + turn_e * d, e - turn_n * d, d + turn_n * e - turn_e * n,
                      n2 + turn_e * d2, e2 - turn_n * d2, d2 + turn_n * e2 - turn_e * n2)
