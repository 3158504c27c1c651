"""The sample clock: every sample's time on the IMU's own clock.

The IMU has no timestamps. A sample's index advances by one per frame, or
by the frame-counter difference where the frame has a counter, so lost
frames leave a gap in time. Replays use ``index / rate`` alone and so are
reproducible. Live, arrival times steer an alpha-beta tracker of the true
period and offset, so a drifting oscillator does not accumulate error and
an outage longer than a counter wrap (256 frames) is bridged from the
arrival times.
"""

from __future__ import annotations

# Tracker gains per sample: ~1 s to pull in an offset, far longer for the period,
# so Bluetooth's bursty delivery (tens of ms of jitter) averages out.
_ALPHA = 0.005
_BETA = 2e-6
_MAX_PERIOD_ERROR = 0.05      # the period stays within ±5 % of nominal
_RESYNC_S = 0.5               # an arrival this far past the prediction bridges an outage


class SampleClock:
    """Gives each frame ``(time s since the first sample, Δt s of IMU samples since the previous)``."""

    def __init__(self, rate_hz: float, track_arrivals: bool = False) -> None:
        if not rate_hz > 0:
            raise ValueError(f"sample rate must be positive, got {rate_hz!r} Hz")
        self.nominal_period_s = 1.0 / rate_hz
        self.period_s = self.nominal_period_s
        self._period_limits_s = ((1 - _MAX_PERIOD_ERROR) * self.nominal_period_s,
                                 (1 + _MAX_PERIOD_ERROR) * self.nominal_period_s)
        self.track_arrivals = track_arrivals
        self.index = -1
        self.t_s = 0.0
        self._last_counter: int | None = None
        self._first_arrival: float | None = None
        self._skipped = 0

    def skip(self) -> None:
        """A frame without a counter was dropped as damaged: the next one is a period later still."""
        self._skipped += 1

    @property
    def rate_hz(self) -> float:
        """The rate in use: nominal in replays, tracked live."""
        return 1.0 / self.period_s

    def stamp(self, counter: int | None, arrival_s: float | None = None) -> tuple[float, float]:
        """Time of the next frame and the time step to it."""
        steps = 1
        if counter is not None and self._last_counter is not None:
            steps = (counter - self._last_counter) % 256 or 256
        elif self._skipped:
            steps += self._skipped
            self._skipped = 0
        self._last_counter = counter
        if self.index < 0:
            self.index = 0
            self._first_arrival = arrival_s
            return 0.0, self.period_s
        self.index += steps
        predicted = self.t_s + steps * self.period_s
        if self.track_arrivals and arrival_s is not None and self._first_arrival is not None:
            predicted, steps = self._track(predicted, steps, arrival_s - self._first_arrival)
        self.t_s = predicted
        # the estimator integrates whole sample periods: the tracker's offset corrections move the
        # time stamps, not the step (Bluetooth bursts would otherwise swing it by ±30 %)
        return predicted, steps * self.period_s

    def _track(self, predicted: float, steps: int, arrival: float) -> tuple[float, int]:
        residual = arrival - predicted
        if residual > _RESYNC_S:
            extra = round(residual / self.period_s)
            self.index += extra
            steps += extra
            predicted += extra * self.period_s
            residual = arrival - predicted
        # a correction smaller than half a period keeps time monotonic (comparisons, not min/max:
        # this runs for every frame of a live flight and of a capture replay)
        half = 0.5 * self.period_s
        correction = _ALPHA * residual
        if correction > half:
            correction = half
        elif correction < -half:
            correction = -half
        period = self.period_s + _BETA * residual / steps
        lo, hi = self._period_limits_s
        self.period_s = lo if period < lo else hi if period > hi else period
        return predicted + correction, steps
