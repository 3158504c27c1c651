"""Vibration levels: the accelerometer's vibration per axis, as MAVLink's VIBRATION, ArduPilot and
QGroundControl read it (the publisher's VIBRATION and the web view's trace both use this meter).

The message's vibration_x/y/z are "vibration levels" in m/s²: ArduPilot takes
the accelerometer minus its 5 Hz low-pass (what is left is vibration, not
flight), squares it, smooths it and takes the root. Here the same quantity
comes from a second-order 5 Hz Butterworth high-pass run over the calibrated
samples since the last reading, its state carried from one reading to the
next, and the RMS over that window. Per frame the meter only keeps the
sample; the filtering runs when a level is read (VIBRATION's 2 Hz).

The filter is :func:`fusion.filters.butterworth_section` run here rather
than ``scipy.signal``'s ``sosfilt`` (see fusion/filters.py for why);
``tests/test_vibration.py`` keeps scipy as the reference, sample for sample.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Sequence

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.filters import butterworth_section

HIGHPASS_HZ = 5.0      # ArduPilot's split between flight and vibration
_MAX_WINDOW_S = 2.0    # samples kept between two readings at most (a reading every 2 s or faster)


class VibrationMeter:
    """Calibrated accelerometer samples (g) in, RMS of their high-passed part per axis (m/s²) out."""

    def __init__(self, sample_rate_hz: float, highpass_hz: float = HIGHPASS_HZ) -> None:
        self._b, self._a = butterworth_section(highpass_hz, sample_rate_hz, highpass=True)
        self._pending: deque[Sequence[float]] = deque(maxlen=int(_MAX_WINDOW_S * sample_rate_hz))
        # transposed direct form II state per axis: (z1, z2)
        self._state: list[list[float]] | None = None
        self._levels = (0.0, 0.0, 0.0)

    def add(self, sample: Sequence[float]) -> None:
        """One calibrated sample (accel x, y, z in g first); cheap: the work waits for ``levels_ms2``."""
        self._pending.append(sample)

    def levels_ms2(self) -> tuple[float, float, float]:
        """Vibration per body axis over the samples since the last call (the last levels if none came)."""
        if not self._pending:
            return self._levels
        (b0, b1, b2), (a1, a2) = self._b, self._a
        if self._state is None:
            # start as if the board had sat at its first sample forever: no step transient
            first = self._pending[0]
            self._state = [[(b1 + b2) * first[axis], b2 * first[axis]] for axis in range(3)]
        levels = []
        for axis in range(3):
            z = self._state[axis]
            z1, z2 = z
            total = 0.0
            for sample in self._pending:
                x = sample[axis]
                y = b0 * x + z1
                z1 = b1 * x - a1 * y + z2
                z2 = b2 * x - a2 * y
                total += y * y
            z[0], z[1] = z1, z2
            levels.append(math.sqrt(total / len(self._pending)) * STANDARD_GRAVITY_MS2)
        self._pending.clear()
        self._levels = (levels[0], levels[1], levels[2])
        return self._levels
