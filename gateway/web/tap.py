"""The web view's side of the live loop: a per-sample tap that keeps only a bounded, decimated history.

The tap runs on the live loop's thread and must cost little per sample: it
runs the accelerometer-only reference (and any estimator a page asked to
compare), buffers the calibrated accelerometer, and every ``every``-th
sample (on the sample clock) appends one point to a bounded deque and
wakes the HTTP threads. Nothing here waits on a browser: the HTTP threads
copy what they need under a lock held for a few microseconds, and a page
that reads slowly just skips points.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from typing import Any, Sequence

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators import ESTIMATORS, make_estimator
from fusion.estimators.base import Attitude, Estimator
from fusion.estimators.baselines import AccelOnly
from fusion.frames import DEG_PER_RAD as _DEG
from fusion.vibration import VibrationMeter
from gateway.pipeline import Pipeline

log = logging.getLogger("imu-gateway")

PUSH_HZ = 30.0          # points per second of flight; the page's update rate at real time
HISTORY_S = 30.0        # the traces' length

# the vibration level over each 0.2 s of samples (fusion.vibration, as VIBRATION computes it), read
# 5 times a second rather than at every point: points in between repeat the level
_VIBRATION_EVERY_S = 0.2


def _degrees(a: Attitude) -> list[float]:
    return [round(a.roll_rad * _DEG, 3), round(a.pitch_rad * _DEG, 3), round(a.yaw_rad * _DEG, 3)]


class WebTap:
    """Per-sample observer of a pipeline; ``points`` holds the last ``HISTORY_S`` of decimated points.

    A point is ``{"t": IMU time s, "fused": [roll, pitch, yaw] °, "est": {name: [roll, pitch, yaw] °},
    "vib": [x, y, z] g RMS, "clip": railed samples per body channel}``; ``est`` always has
    ``accel-only`` and every estimator a page is comparing.
    """

    def __init__(self, pipeline: Pipeline, rate_hz: float, configured: str) -> None:
        self.pipeline = pipeline
        self.configured = configured
        self.every = max(1, round(rate_hz / PUSH_HZ))
        self.points: deque[tuple[int, dict[str, Any]]] = deque(maxlen=math.ceil(HISTORY_S * rate_hz / self.every))
        self.seq = 0                          # number of the latest point
        self.changed = threading.Condition()  # notified on each point (and by the health ticker)
        self._period_s = 1.0 / rate_hz
        self._raw = AccelOnly()
        self._vibration = VibrationMeter(rate_hz)
        self._accel_samples = 0
        self._vibration_block = max(1, round(rate_hz * _VIBRATION_EVERY_S))
        self._vibration_g = (0.0, 0.0, 0.0)
        self._count = 0
        self._prev_t_s: float | None = None
        # estimators pages compare: watchers per name (HTTP threads), and the running set (this thread)
        self._watchers: dict[str, int] = {}
        self._wanted: frozenset[str] = frozenset()
        self._running_names: frozenset[str] = frozenset()
        self._running: dict[str, Estimator] = {}
        self._latest: dict[str, Attitude] = {}

    def watch(self, name: str) -> None:
        """A page shows ``name`` in its right-hand slot: run it from the next sample on."""
        if name not in ESTIMATORS:
            raise ValueError(f"unknown estimator {name!r}")
        if name in (AccelOnly.name, self.configured):
            return
        with self.changed:
            self._watchers[name] = self._watchers.get(name, 0) + 1
            self._wanted = frozenset(self._watchers)

    def unwatch(self, name: str) -> None:
        with self.changed:
            if name in self._watchers:
                self._watchers[name] -= 1
                if not self._watchers[name]:
                    del self._watchers[name]
                self._wanted = frozenset(self._watchers)

    def _follow_watchers(self) -> None:
        wanted = self._wanted
        self._running = {name: self._running.get(name) or make_estimator(name) for name in wanted}
        self._latest = {name: a for name, a in self._latest.items() if name in wanted}
        self._running_names = wanted

    def on_sample(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float],
                  attitude: Attitude) -> None:
        """One sample from the pipeline (after the publisher); a failure here stops the view, not the loop.

        An exception out of a tap would cost the rest of the chunk's frames their MAVLink messages.
        """
        try:
            self._take(t_s, counts, sample, attitude)
        except Exception:
            log.exception("web view: the page's tap failed and is switched off; MAVLink goes on")
            self.pipeline.remove_tap(self.on_sample)

    def _take(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float], attitude: Attitude) -> None:
        # whole sample periods, as the pipeline's estimator integrates them (the clock's offset
        # corrections move the stamps, not the step)
        steps = 1 if self._prev_t_s is None else max(1, round((t_s - self._prev_t_s) / self._period_s))
        self._prev_t_s = t_s
        dt_s = steps * self._period_s
        railed = self.pipeline.railed_mask if counts is not None else 0
        raw = self._raw.update(sample, dt_s, railed)
        if self._wanted is not self._running_names:
            self._follow_watchers()
        for name, estimator in self._running.items():
            self._latest[name] = estimator.update(sample, dt_s, railed)
        self._vibration.add(sample)
        self._accel_samples += 1
        self._count += 1
        if self._count >= self.every:
            self._count = 0
            self._emit(t_s, attitude, raw)

    def _emit(self, t_s: float, attitude: Attitude, raw: Attitude) -> None:
        if self._accel_samples >= self._vibration_block:
            self._accel_samples = 0
            x, y, z = self._vibration.levels_ms2()
            self._vibration_g = (x / STANDARD_GRAVITY_MS2, y / STANDARD_GRAVITY_MS2, z / STANDARD_GRAVITY_MS2)
        vibration = self._vibration_g
        estimates = {AccelOnly.name: _degrees(raw)}
        for name, a in self._latest.items():
            estimates[name] = _degrees(a)
        point = {"t": round(t_s, 4), "fused": _degrees(attitude), "est": estimates,
                 "vib": [round(v, 4) for v in vibration], "clip": list(self.pipeline.clip_counts)}
        with self.changed:
            self.seq += 1
            self.points.append((self.seq, point))
            self.changed.notify_all()

    def points_after(self, seq: int) -> list[dict[str, Any]]:
        """The points newer than ``seq`` still held (all of them for 0); call with ``changed`` held."""
        new = min(self.seq - seq, len(self.points)) if seq < self.seq else 0
        if new <= 0:
            return []
        return [point for _, point in list(self.points)[-new:]]
