"""The Butterworth section (fusion/filters.py) against ``scipy.signal.butter``, the design it writes out.

scipy.signal is imported inside the tests (a second of CPU for every test worker at collection otherwise).
"""

from __future__ import annotations

import numpy as np
import pytest

from fusion.filters import butterworth_lowpass, butterworth_section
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
