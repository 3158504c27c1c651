"""Damaged frames the framing cannot see: values the board cannot send.

Protocol 1 has no checksum, so a byte changed on the link inside a frame's
payload yields a well-formed frame with a wrong value. A changed high-nibble
byte moves a 12-bit count by multiples of 256, a changed low byte by up to
255. Two things a real board never does catch most of them, and both need the
board's ranges (the decoder knows counts only, so this is a stage of its own):

- **out of range**: a count whose calibrated value is beyond ``RANGE_MARGIN``
  times the sensor's rated range (wide: real sensors go well past their rating
  before they saturate, and fast hand-held rotation reaches 1,350 °/s) (the accelerometer's g-select range, the
  board's ``gyro_range_dps``); counts at the ADC's ends pass, as a railed
  sensor gives them (:mod:`fusion.saturation` reports those);
- **implausible jump**: a count that moved further in one sample than a
  full-range sine at the anti-aliasing filter's cut-off (``ANTI_ALIAS_HZ``)
  can move it, from both the last accepted frame and the frame just before.
  Nothing slower than that bound is rejected: clipped rotor vibration and a
  gyro coming off its rail are real, and a lost sample costs more than a
  damaged one passed. Comparing with both costs a real step
  (a knock) one sample, and a lone spike is rejected without waiting for the
  next frame, so no frame is delayed.

A rejected frame is dropped (one sample of 510) and counted by kind in the
decoder's :class:`~gateway.framing.DecoderStats`; it moves from ``frames`` to
its error kind there, so ``frames`` stays the samples that went on.
"""

from __future__ import annotations

import logging
import math
from typing import Sequence

from fusion.boards import Calibration
from fusion.saturation import ADC_END_COUNTS, accel_range_g
from gateway.framing import MIN_FRAME_SHARE, DecoderStats, Protocol1Decoder, Protocol2Decoder, RawFrame, ValueFrame

log = logging.getLogger("imu-gateway")

RANGE_MARGIN = 3.0
# the boards' 4th-order anti-aliasing low-pass (docs/conventions.md §1): no channel moves faster than a
# sine of its full rated range at this frequency, 2π f A per second
ANTI_ALIAS_HZ = 160.0
# a board file without gyro_range_dps: the gyro's range is taken as this share of the ADC's span
_UNRATED_SHARE = 0.5


class FrameScreen:
    """Counts (board order) → accepted or not; a dozen integer compares per frame."""

    def __init__(self, calibration: Calibration, stats: DecoderStats, rate_hz: float) -> None:
        board = calibration.board
        full_scale = (1 << board.adc_bits) - 1
        self.stats = stats
        low, high, step = [], [], []
        for ch in range(6):
            k, bias = float(calibration.k[ch]), float(calibration.bias_v[ch])
            counts_per_unit = 1.0 / abs(k) / calibration.volts_per_count   # per g or per °/s
            if ch < 3:
                rated_counts = accel_range_g(calibration.accel_range) * counts_per_unit
            else:
                rated_counts = (board.gyro_range_dps * counts_per_unit if board.gyro_range_dps
                                else _UNRATED_SHARE * full_scale)
            step.append(2 * math.pi * ANTI_ALIAS_HZ * rated_counts / rate_hz)
            centre = bias / calibration.volts_per_count
            low.append(max(ADC_END_COUNTS, centre - RANGE_MARGIN * rated_counts))
            high.append(min(full_scale - ADC_END_COUNTS, centre + RANGE_MARGIN * rated_counts))
        self._ends = (ADC_END_COUNTS, full_scale - ADC_END_COUNTS)
        self._low, self._high, self._step = tuple(low), tuple(high), tuple(step)
        self._accepted: Sequence[int] | None = None
        self._previous: Sequence[int] | None = None

    def accept(self, counts: Sequence[int]) -> bool:
        """True for a frame the board can have sent; False (counted) for a damaged one."""
        lo_end, hi_end = self._ends
        low, high = self._low, self._high
        for ch in range(6):
            c = counts[ch]
            if (c < low[ch] or c > high[ch]) and lo_end < c < hi_end:
                self.stats.out_of_range += 1
                self.stats.frames -= 1
                self._previous = counts
                return False
        accepted, previous = self._accepted, self._previous
        self._previous = counts
        if accepted is not None:
            step = self._step
            for ch in range(6):
                c, limit = counts[ch], step[ch]
                if abs(c - accepted[ch]) > limit and abs(c - previous[ch]) > limit:  # type: ignore[index]
                    self.stats.implausible_jump += 1
                    self.stats.frames -= 1
                    return False
        self._accepted = counts
        return True


LOCK_FRAMES = 8


class LinkLock:
    """A live link's frames count only once it has carried ``LOCK_FRAMES`` consistent frames in a row.

    Random bytes decode a frame now and then (about one in 33 kB), so garbage on a live port would
    otherwise give a sample, and an ATTITUDE, now and then. Consistent: each read that brings frames
    is mostly frames since the read before that brought any (``MIN_FRAME_SHARE`` of its bytes, the
    rule a recording meets; noise between frames on a real link is far less), and their counters
    (where the variant has them) are one apart. The frames of a run wait (at most ``LOCK_FRAMES``,
    16 ms at 510 Hz) and go on together once it is long enough, so a clean link loses none; frames
    of a run that breaks are dropped, moved from the decoder's ``frames`` to ``dropped`` here. Once
    locked, every frame goes on, damaged or not (the decoder and :class:`FrameScreen` judge those).
    ``reset`` asks for a new run (a device that comes back).
    """

    def __init__(self, decoder: Protocol1Decoder | Protocol2Decoder, frames_needed: int = LOCK_FRAMES) -> None:
        self.decoder = decoder
        self.frames_needed = frames_needed
        self.dropped = 0
        self._run: list[RawFrame | ValueFrame] = []
        self.reset()

    def reset(self) -> None:
        self.locked = False
        self._break()
        self._bytes_mark = self.decoder.bytes_in
        self._frame_bytes_mark = self.decoder.frame_bytes

    def _break(self) -> None:
        """The run so far was not a link's: its frames are dropped."""
        self.dropped += len(self._run)
        self.decoder.stats.frames -= len(self._run)
        self._run = []

    def admit(self, frames: Sequence[RawFrame | ValueFrame]) -> Sequence[RawFrame | ValueFrame]:
        """The frames that go on after this read: none while a run is short, the run and the rest once
        it is long enough, every frame once locked."""
        if self.locked or not frames:
            return frames
        decoder = self.decoder
        span_bytes = decoder.bytes_in - self._bytes_mark
        frame_bytes = decoder.frame_bytes - self._frame_bytes_mark
        self._bytes_mark, self._frame_bytes_mark = decoder.bytes_in, decoder.frame_bytes
        if frame_bytes < MIN_FRAME_SHARE * span_bytes:
            self._run.extend(frames)
            self._break()
            return ()
        for i, frame in enumerate(frames):
            counter = frame.counter if isinstance(frame, RawFrame) else None
            last = self._run[-1] if self._run else None
            if (counter is not None and isinstance(last, RawFrame) and last.counter is not None
                    and (counter - last.counter) & 0xFF != 1):
                self._break()
            self._run.append(frame)
            if len(self._run) >= self.frames_needed:
                self.locked = True
                run, self._run = self._run, []
                log.info("the link carries consistent frames: samples go on (%d frames dropped before)",
                         self.dropped)
                return [*run, *frames[i + 1:]]
        return ()
