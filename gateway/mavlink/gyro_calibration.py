"""MAV_CMD_PREFLIGHT_CALIBRATION (gyro): hold still, average the gyro, store the biases as parameters;
and what every calibration from the ground station shares (``accel_calibration`` has the others).

The samples come from a tap on the pipeline (``add_tap``/``remove_tap``), so
a calibration costs nothing per frame except while it collects.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Callable, Protocol, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import Calibration
from gateway.mavlink.parameters import ParamStore
from gateway.mavlink.responder import Request, Responder
from gateway.peerlog import peer_log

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


class StillWindow:
    """Samples from the pipeline's tap until ``seconds`` of them are in, then ``done(counts, samples)``
    once; ``failed(text)`` when protocol 2 gives no counts or the frames do not come."""

    def __init__(self, pipeline: Tappable, sample_rate_hz: float, seconds: float,
                 done: Callable[[list[Sequence[int]], list[Sequence[float]]], None],
                 failed: Callable[[str], None]) -> None:
        self.pipeline = pipeline
        self.needed = int(seconds * sample_rate_hz)
        self.deadline_s = time.monotonic() + seconds + _CALIBRATION_GRACE_S
        self.done, self.failed = done, failed
        self.counts: list[Sequence[int]] = []
        self.samples: list[Sequence[float]] = []
        pipeline.add_tap(self._collect)

    def _collect(self, _t_s: float, counts: Sequence[int] | None, sample: Sequence[float], _attitude) -> None:
        if len(self.counts) >= self.needed:
            return     # handed over on an earlier frame of the same chunk
        if counts is None:
            self.stop()
            self.failed("needs protocol 1 (raw counts)")
            return
        self.counts.append(counts)
        self.samples.append(sample)
        if len(self.counts) >= self.needed:
            self.stop()
            self.done(self.counts, self.samples)

    def poll(self) -> None:
        if time.monotonic() > self.deadline_s:
            self.stop()
            self.failed("no frames from the IMU")

    def stop(self) -> None:
        self.pipeline.remove_tap(self._collect)
        self.deadline_s = math.inf


def motion(samples: list[Sequence[float]]) -> str | None:
    """Why these samples are not of a still board (the gyro calibration's limits), or None."""
    import numpy as np  # only here: calibrations are rare, the service per-frame free

    values = np.asarray(samples, dtype=float)
    accel_std = float(np.std(values[:, :3], axis=0).max())
    rate_std = float(np.std(values[:, 3:], axis=0).max())
    if rate_std > GYRO_STILL_STD_DPS or accel_std > ACCEL_STILL_STD_G:
        return f"board moved ({rate_std:.1f} deg/s, {accel_std:.2f} g std)"
    return None


def mean_accel_g(samples: list[Sequence[float]]) -> tuple[float, float, float]:
    import numpy as np

    x, y, z = np.mean(np.asarray(samples, dtype=float)[:, :3], axis=0)
    return float(x), float(y), float(z)


class Exchange:
    """What the calibrations share: one at a time, the asker, the final COMMAND_ACK and STATUSTEXT."""

    name = ""

    def __init__(self, pipeline: Tappable, calibration: Callable[[], Calibration], store: ParamStore,
                 responder: Responder, sample_rate_hz: float, broadcast_param: Callable[[str], None]) -> None:
        """``broadcast_param`` sends a changed parameter's PARAM_VALUE to every link."""
        self.pipeline, self.calibration, self.store = pipeline, calibration, store
        self.responder = responder
        self.sample_rate_hz = sample_rate_hz
        self.broadcast_param = broadcast_param
        self.request: Request | None = None
        self.window: StillWindow | None = None

    @property
    def running(self) -> bool:
        return self.request is not None

    def hold_still(self, request: Request, seconds: float,
                   done: Callable[[list[Sequence[int]], list[Sequence[float]]], None]) -> None:
        """Start: ask the user to hold the board still, collect ``seconds`` of samples, then ``done``
        with them if the board was still (refused with the reason if not)."""
        def collected(counts: list[Sequence[int]], samples: list[Sequence[float]]) -> None:
            moved = motion(samples)
            if moved:
                self.finish(f"{self.name} refused: {moved}", False)
            else:
                done(counts, samples)

        self.request = request
        self.window = StillWindow(self.pipeline, self.sample_rate_hz, seconds, collected,
                                  lambda why: self.finish(f"{self.name} failed: {why}", False))
        self.say(f"{self.name}: hold still {seconds:g} s")
        peer_log.info("calibration requested", "%s requested on %s: collecting %g s", self.name,
                      request.endpoint.url, seconds)

    def poll(self) -> None:
        """Fail a collection whose frames do not come."""
        if self.window is not None and self.running:
            self.window.poll()

    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT to the asker, in lines of at most 50 characters (what one holds), broken at spaces."""
        line = ""
        for word in text.split(" "):
            if line and len(line) + 1 + len(word) > 50:
                self.responder.statustext(self.request, severity, line)
                line = word
            else:
                line = f"{line} {word}" if line else word
        self.responder.statustext(self.request, severity, line)

    def finish(self, text: str, ok: bool) -> None:
        request = self.request
        assert request is not None
        if ok:          # a success takes seconds of still frames: no peer can repeat it fast
            log.info("%s done: %s", self.name, text)
        else:
            peer_log.warning("calibration failed", "%s failed: %s", self.name, text)
        self.responder.reply(request, self.responder.mav.command_ack_encode(
            mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED,
            0, 0, *request.sender))
        self.say(text, mavlink.MAV_SEVERITY_INFO if ok else mavlink.MAV_SEVERITY_WARNING)
        self.request = None



class GyroCalibration(Exchange):
    """One gyro calibration at a time; the biases go through the parameter store (and persist)."""

    name = "gyro calibration"

    def start(self, request: Request) -> None:
        self.hold_still(request, GYRO_CALIBRATION_S, self._compute)

    def _compute(self, counts: list[Sequence[int]], _samples: list[Sequence[float]]) -> None:
        import numpy as np

        volts = np.mean(np.asarray(counts, dtype=float)[:, 3:], axis=0) * self.calibration().volts_per_count
        names = [f"CAL_W{axis}_BIAS" for axis in "XYZ"]
        refused = self.store.set_all({name: float(v) for name, v in zip(names, volts, strict=True)})
        if refused:
            self.finish(f"gyro calibration failed: {refused}", False)
            return
        for name in names:
            self.broadcast_param(name)
        self.finish("gyro bias " + " ".join(f"{v:.4f}" for v in volts) + " V", True)
