"""Railed (saturated) channels: which of a frame's six channels sit at a limit of the sensor or the ADC.

A channel is railed when its count is within :data:`ADC_END_COUNTS` of either
end of the converter, or when its calibrated value is beyond
:data:`NEAR_RANGE_SHARE` of the sensor's rated range (the accelerometer's
g-select range, the board's ``gyro_range_dps``) and has not moved by more than
one count since the previous frame: a sensor past its range holds its output
flat, a real signal that large does not stay on one count at 510 Hz.

The mask is in body axis order (after mounting): bits 0–2 accelerometer x, y,
z; bits 3–5 gyro x, y, z. :class:`RailDetector` also keeps the cumulative
count of railed samples per body channel (VIBRATION's clipping counters) and
the number of railing episodes (a run of railed frames, any channel).
"""

from __future__ import annotations

import logging
from typing import NamedTuple, Sequence

from fusion.boards import Calibration

log = logging.getLogger("imu-gateway")

ADC_END_COUNTS = 2
NEAR_RANGE_SHARE = 0.95
ACCEL_MASK = 0b000111
GYRO_MASK = 0b111000
CHANNEL_NAMES = ("accel x", "accel y", "accel z", "gyro x", "gyro y", "gyro z")
# at most one log line per this many seconds of frames (a vibrating accelerometer rails 30 times a second)
LOG_EVERY_FRAMES = 510 * 10


class RailEpisode(NamedTuple):
    """One run of railed frames: which body channels railed in it, and for how many frames (for the log)."""

    number: int          # 1, 2, … since start
    channels: int        # body mask, union over the run
    frames: int

    def text(self) -> str:
        """One short line (≤ 50 characters, a STATUSTEXT's size)."""
        names = ", ".join(n for i, n in enumerate(CHANNEL_NAMES) if self.channels >> i & 1)
        return f"IMU railed: {names} ({self.frames} fr)"[:50]


def accel_range_g(accel_range: str) -> float:
    """``"4g"`` → 4.0."""
    return float(accel_range.rstrip("g"))


class RailDetector:
    """Counts (board order) → railed mask (body order), per frame; a handful of integer compares."""

    def __init__(self, calibration: Calibration) -> None:
        board = calibration.board
        full_scale = (1 << board.adc_bits) - 1
        ranges = [accel_range_g(calibration.accel_range)] * 3 + [board.gyro_range_dps or float("inf")] * 3
        low, high, near_low, near_high = [], [], [], []
        for ch in range(6):
            k, bias = float(calibration.k[ch]), float(calibration.bias_v[ch])
            # the counts where the value reaches ±NEAR_RANGE_SHARE of the range (k may be negative)
            ends = sorted((bias + sign * NEAR_RANGE_SHARE * ranges[ch] / k) / calibration.volts_per_count
                          for sign in (-1.0, 1.0))
            low.append(ADC_END_COUNTS)
            high.append(full_scale - ADC_END_COUNTS)
            near_low.append(ends[0])
            near_high.append(ends[1])
        self._low, self._high = tuple(low), tuple(high)
        self._near_low, self._near_high = tuple(near_low), tuple(near_high)
        # counts strictly inside both limits cannot be railed: the common case, tested first in one go
        self._quiet = tuple((max(a, b), min(c, d)) for a, b, c, d in zip(low, near_low, high, near_high, strict=True))
        # board channel → body bit, with the mounting folded in
        bits = [0] * 6
        for group in (0, 3):
            for body_axis, (board_axis, _sign) in enumerate(board.mounting):
                bits[group + board_axis] = 1 << (group + body_axis)
        self._bits = tuple(bits)
        self._previous: Sequence[int] | None = None
        self.clip_counts = [0] * 6      # railed samples per body channel since start
        self.episodes = 0               # runs of railed frames since start
        self.mask = 0                   # the last frame's mask
        self._run_channels = 0
        self._run_frames = 0
        self._frames = 0
        self._logged_at = -LOG_EVERY_FRAMES
        self._logged_episodes = 0

    def _end_episode(self) -> None:
        """Log the episode that just ended (rate-limited; the publisher announces each one)."""
        episode = RailEpisode(self.episodes, self._run_channels, self._run_frames)
        if self._frames - self._logged_at >= LOG_EVERY_FRAMES:
            more = self.episodes - self._logged_episodes - 1
            log.warning("%s%s", episode.text(), f"; {more} more episodes since the last report" if more > 0 else "")
            self._logged_at, self._logged_episodes = self._frames, self.episodes
        self._run_channels = self._run_frames = 0

    def check(self, counts: Sequence[int]) -> int:
        """The railed mask of one frame's counts; updates the counters."""
        (l0, h0), (l1, h1), (l2, h2), (l3, h3), (l4, h4), (l5, h5) = self._quiet
        c0, c1, c2, c3, c4, c5 = counts
        # unrolled: this runs on every frame, and the loop below costs several times as much
        if l0 < c0 < h0 and l1 < c1 < h1 and l2 < c2 < h2 and l3 < c3 < h3 and l4 < c4 < h4 and l5 < c5 < h5:
            self._previous = counts
            self._frames += 1
            if self.mask:
                self._end_episode()
                self.mask = 0
            return 0
        mask = 0
        previous = self._previous
        for ch in range(6):
            c = counts[ch]
            if c <= self._low[ch] or c >= self._high[ch]:
                mask |= self._bits[ch]
            elif ((c <= self._near_low[ch] or c >= self._near_high[ch])
                  and previous is not None and -1 <= c - previous[ch] <= 1):
                mask |= self._bits[ch]
        self._previous = counts
        self._frames += 1
        if mask:
            if not self.mask:
                self.episodes += 1
            self._run_channels |= mask
            self._run_frames += 1
            for axis in range(6):
                if mask >> axis & 1:
                    self.clip_counts[axis] += 1
        elif self.mask:
            self._end_episode()
        self.mask = mask
        return mask
