"""MAV_CMD_PREFLIGHT_CALIBRATION (gyro): hold still, average the gyro, store the biases as parameters.

The samples come from a tap on the pipeline (``add_tap``/``remove_tap``), so
the calibration costs nothing per frame except while it runs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import Calibration
from gateway.mavlink.parameters import ParamStore
from gateway.mavlink.responder import Request, Responder

log = logging.getLogger("imu-gateway")

GYRO_CALIBRATION_S = 3.0
# a still board's gyro scatters by noise and one count (~1 °/s on TS2); more is motion
GYRO_STILL_STD_DPS = 2.0
ACCEL_STILL_STD_G = 0.05
_CALIBRATION_GRACE_S = 5.0   # beyond the collection time, before "no frames"


class Tappable(Protocol):
    """What of the pipeline a calibration uses: a tap on its samples."""

    def add_tap(self, tap: Callable) -> None: ...
    def remove_tap(self, tap: Callable) -> None: ...


@dataclass
class _Run:
    """Samples of a still board, collected from the pipeline's tap."""

    request: Request
    needed: int
    deadline_s: float      # monotonic time by which the frames must have come
    gyro_counts: list[Sequence[int]] = field(default_factory=list)
    rates_dps: list[Sequence[float]] = field(default_factory=list)
    accel_g: list[Sequence[float]] = field(default_factory=list)


class GyroCalibration:
    """One gyro calibration at a time; the biases go through the parameter store (and persist)."""

    def __init__(self, pipeline: Tappable, calibration: Callable[[], Calibration], store: ParamStore,
                 responder: Responder, sample_rate_hz: float, broadcast_param: Callable[[str], None]) -> None:
        self.pipeline = pipeline
        self.calibration = calibration
        self.store = store
        self.responder = responder
        self.sample_rate_hz = sample_rate_hz
        self.broadcast_param = broadcast_param
        self._run: _Run | None = None

    @property
    def running(self) -> bool:
        return self._run is not None

    def start(self, request: Request, ack: Callable[[int], None]) -> None:
        """Begin collecting; ``ack`` sends the command's first COMMAND_ACK (IN_PROGRESS, or busy)."""
        if self._run is not None:
            ack(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        self._run = _Run(request, int(GYRO_CALIBRATION_S * self.sample_rate_hz),
                         time.monotonic() + GYRO_CALIBRATION_S + _CALIBRATION_GRACE_S)
        self.pipeline.add_tap(self._collect)
        ack(mavlink.MAV_RESULT_IN_PROGRESS)
        self.responder.statustext(request, mavlink.MAV_SEVERITY_INFO,
                                  f"gyro calibration: hold still {GYRO_CALIBRATION_S:g} s")
        log.info("gyro calibration requested on %s: collecting %.0f s", request.endpoint.url, GYRO_CALIBRATION_S)

    def poll(self) -> None:
        if self._run is not None and time.monotonic() > self._run.deadline_s:
            self._finish("gyro calibration failed: no frames from the IMU", mavlink.MAV_RESULT_FAILED)

    def _collect(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float], _attitude) -> None:
        run = self._run
        if run is None:
            return   # finished on an earlier frame of the same chunk
        if counts is None:
            self._finish("gyro calibration needs protocol 1 (raw counts)", mavlink.MAV_RESULT_FAILED)
            return
        run.gyro_counts.append(counts[3:])
        run.rates_dps.append(sample[3:])
        run.accel_g.append(sample[:3])
        if len(run.gyro_counts) >= run.needed:
            self._compute()

    def _compute(self) -> None:
        import numpy as np  # only here: the calibration is rare, the service per-frame free

        run = self._run
        assert run is not None
        rate_std = np.std(np.asarray(run.rates_dps), axis=0).max()
        accel_std = np.std(np.asarray(run.accel_g), axis=0).max()
        if rate_std > GYRO_STILL_STD_DPS or accel_std > ACCEL_STILL_STD_G:
            self._finish(f"gyro cal refused: board moved ({rate_std:.1f} deg/s, {accel_std:.2f} g std)",
                         mavlink.MAV_RESULT_FAILED)
            return
        volts = np.mean(np.asarray(run.gyro_counts, dtype=float), axis=0) * self.calibration().volts_per_count
        for axis, bias_v in zip("XYZ", volts, strict=True):
            refused = self.store.set(f"CAL_W{axis}_BIAS", float(bias_v))
            if refused:
                self._finish(f"gyro calibration failed: {refused}", mavlink.MAV_RESULT_FAILED)
                return
        for axis in "XYZ":
            self.broadcast_param(f"CAL_W{axis}_BIAS")
        text = "gyro bias " + " ".join(f"{v:.4f}" for v in volts) + " V"
        log.info("gyro calibration done: %s", text)
        self._finish(text, mavlink.MAV_RESULT_ACCEPTED)

    def _finish(self, text: str, result: int) -> None:
        run = self._run
        assert run is not None
        self._run = None
        self.pipeline.remove_tap(self._collect)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            log.warning("%s", text)
        self.responder.reply(run.request, self.responder.mav.command_ack_encode(
            mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, result, 0, 0, *run.request.sender))
        self.responder.statustext(run.request, mavlink.MAV_SEVERITY_INFO if result == mavlink.MAV_RESULT_ACCEPTED
                                  else mavlink.MAV_SEVERITY_WARNING, text)
