"""The vibration meter against scipy's own Butterworth design and filter (the reference it replaces).

scipy.signal is imported inside the tests (a second of CPU for every test worker at collection otherwise).
"""

from __future__ import annotations

import numpy as np
import pytest

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.vibration import VibrationMeter
from tests.support import SCIENCE_GROUP

pytestmark = SCIENCE_GROUP


def test_levels_are_the_rms_of_scipys_filter_over_each_window_with_its_state_carried():
    from scipy import signal

    rate_hz = 510.0
    rng = np.random.default_rng(3)
    t = np.arange(2040) / rate_hz
    accel_g = np.column_stack([0.02 * np.sin(2 * np.pi * 0.5 * t), np.zeros_like(t), -np.ones_like(t)])
    accel_g += 0.3 * np.sin(2 * np.pi * 40 * t)[:, None] + rng.normal(0, 0.05, accel_g.shape)
    sos = signal.butter(2, 5.0, "highpass", fs=rate_hz, output="sos")
    zi = signal.sosfilt_zi(sos)[:, :, None] * (accel_g[0] * STANDARD_GRAVITY_MS2)
    meter = VibrationMeter(rate_hz)
    for window in np.split(accel_g, [255, 510, 1530]):        # readings of unequal windows
        for sample in window:
            meter.add(tuple(sample) + (0.0, 0.0, 0.0))
        high, zi = signal.sosfilt(sos, window * STANDARD_GRAVITY_MS2, axis=0, zi=zi)
        assert meter.levels_ms2() == pytest.approx(tuple(np.sqrt(np.mean(high ** 2, axis=0))), rel=1e-9)


def test_a_still_board_reads_no_vibration_and_a_reading_with_nothing_new_repeats_the_last():
    meter = VibrationMeter(510.0)
    for _ in range(510):
        meter.add((0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
    assert meter.levels_ms2() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert meter.levels_ms2() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
