"""Vibration levels: the accelerometer's vibration per axis, as MAVLink's VIBRATION, ArduPilot and
QGroundControl read it (the publisher's VIBRATION and the web view's trace both use this meter).

The message's vibration_x/y/z are "vibration levels" in m/s²: ArduPilot takes
the accelerometer minus its 5 Hz low-pass (what is left is vibration, not
flight), squares it, smooths it and takes the root. Here the same quantity
comes from a 5 Hz Butterworth high-pass (scipy) run over the calibrated
samples since the last message, its filter state carried from one message
to the next, and the RMS over that window. Per frame the meter only keeps
the sample; the filtering runs at the message rate (2 Hz by default).
"""

from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np
from scipy import signal

from fusion.boards import STANDARD_GRAVITY_MS2

HIGHPASS_HZ = 5.0      # ArduPilot's split between flight and vibration
_MAX_WINDOW_S = 2.0    # samples kept between two messages at most (VIBRATION at 0.5 Hz or faster)


class VibrationMeter:
    """Calibrated accelerometer samples (g) in, RMS of their high-passed part per axis (m/s²) out."""

    def __init__(self, sample_rate_hz: float, highpass_hz: float = HIGHPASS_HZ) -> None:
        self._sos = signal.butter(2, highpass_hz, "highpass", fs=sample_rate_hz, output="sos")
        self._pending: deque[Sequence[float]] = deque(maxlen=int(_MAX_WINDOW_S * sample_rate_hz))
        self._zi: np.ndarray | None = None
        self._levels = (0.0, 0.0, 0.0)

    def add(self, sample: Sequence[float]) -> None:
        """One calibrated sample (accel x, y, z in g first); cheap: the work waits for ``levels_ms2``."""
        self._pending.append(sample[:3])

    def levels_ms2(self) -> tuple[float, float, float]:
        """Vibration per body axis over the samples since the last call (the last levels if none came)."""
        if not self._pending:
            return self._levels
        accel = np.asarray(self._pending, dtype=float)[:, :3] * STANDARD_GRAVITY_MS2
        self._pending.clear()
        if self._zi is None:
            # start as if the board had sat at its first sample forever: no step transient
            self._zi = signal.sosfilt_zi(self._sos)[:, :, None] * accel[0]
        high, self._zi = signal.sosfilt(self._sos, accel, axis=0, zi=self._zi)
        x, y, z = np.sqrt(np.mean(high * high, axis=0))
        self._levels = (float(x), float(y), float(z))
        return self._levels
