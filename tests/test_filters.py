"""The Butterworth section (fusion/filters.py) against ``scipy.signal.butter``, the design it writes out.

scipy.signal is imported inside the tests (a second of CPU for every test worker at collection otherwise).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.filters import NedLowpass, butterworth_lowpass, butterworth_section
from tests.support import SCIENCE_GROUP

pytestmark = SCIENCE_GROUP


@pytest.mark.parametrize("highpass", [False, True])
@pytest.mark.parametrize("corner_hz, rate_hz", [(0.5, 510.0), (1.0, 285.714), (5.0, 286.0), (5.0, 510.0),
                                                (5.0, 1000.0), (20.0, 1000.0)])
def test_the_section_is_scipys_butterworth(corner_hz, rate_hz, highpass):
    from scipy import signal

    (b0, b1, b2), (a1, a2) = butterworth_section(corner_hz, rate_hz, highpass)
    b, a = signal.butter(2, corner_hz, "highpass" if highpass else "lowpass", fs=rate_hz)
    assert np.allclose([b0, b1, b2], b, rtol=1e-9, atol=1e-15)
    assert np.allclose([1.0, a1, a2], a, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("corner_hz, rate_hz", [(0.5, 510.0), (1.0, 285.714), (5.0, 100.0), (20.0, 1000.0),
                                                (300.0, 510.0)])
def test_the_estimators_lowpass_is_scipys_below_0_45_of_the_rate(corner_hz, rate_hz):
    """The default estimator's form (b0, a1, a2); a corner past 0.45 of the rate is designed at 0.45."""
    from scipy import signal

    b0, a1, a2 = butterworth_lowpass(corner_hz, 1.0 / rate_hz)
    b, a = signal.butter(2, min(corner_hz, 0.45 * rate_hz), fs=rate_hz)
    assert np.allclose([b0, 2 * b0, b0], b, rtol=1e-9, atol=1e-15)
    assert np.allclose([1.0, a1, a2], a, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("rest_g", [(0.0, 0.0, -1.0), (0.3, -0.5, 0.8)])
def test_the_ned_lowpass_filters_each_axis_as_scipys_lfilter_from_its_settled_state(rest_g):
    """The estimator's NED low-pass, started settled on a force (1 g straight up, or where a railed gyro left
    the estimate), is scipy's lfilter on each axis from that steady state."""
    from scipy import signal

    dt_s = 1.0 / 286.0
    rng = np.random.default_rng(5)
    force = np.array(rest_g) + rng.normal(0.0, 0.3, (2000, 3))
    lowpass = NedLowpass()
    lowpass.design(0.2, dt_s)
    lowpass.settle(*rest_g)
    out = np.array([lowpass.step(*f) for f in force.tolist()])
    b0, a1, a2 = butterworth_lowpass(0.2, dt_s)
    b, a = [b0, 2 * b0, b0], [1.0, a1, a2]
    for axis, rest in enumerate(rest_g):
        reference, _ = signal.lfilter(b, a, force[:, axis], zi=signal.lfilter_zi(b, a) * rest)
        assert np.allclose(out[:, axis], reference, rtol=0, atol=1e-9)


def test_turning_the_ned_lowpass_turns_what_it_holds():
    """Settled on gravity and turned by a small rotation, the low-pass holds gravity turned: fed the turned
    gravity, it has nothing to settle (unturned, it starts 0.01 g off and takes seconds to follow)."""
    turned = (0.0, math.radians(0.6), -1.0)          # v + e × v for e = (0.6°, 0, 0) rad, v = (0, 0, −1) g

    def departure_g(turn_rad: float) -> float:
        lowpass = NedLowpass()
        lowpass.design(0.2, 1.0 / 510.0)
        lowpass.settle()
        lowpass.turn(turn_rad, 0.0)
        return float(np.abs(np.array([lowpass.step(*turned) for _ in range(510)]) - turned).max())

    assert departure_g(math.radians(0.6)) < 1e-9
    assert departure_g(0.0) > 0.01
