"""The accelerometer from the ground station: level horizon and the six-position calibration.

Both follow the exchange ArduPilot's ground stations drive (MAVProxy's
``ahrstrim`` and ``accelcal``, Mission Planner, QGroundControl for ArduPilot):

- MAV_CMD_PREFLIGHT_CALIBRATION param5 = 2, level horizon: the board held
  still, the mounting trim (MNT_TRIM_ROLL/PITCH) is set so the present
  attitude reads level.
- param5 = 1, accelerometer: for each position the gateway asks with a
  STATUSTEXT "Place vehicle … and press any key." (and, for newer ground
  stations, a COMMAND_LONG MAV_CMD_ACCELCAL_VEHICLE_POS naming it); the user
  answers with COMMAND_ACK (command = position 1–6, result 1: MAVProxy) or
  MAV_CMD_ACCELCAL_VEHICLE_POS (param1 = position). The gateway then averages
  the live stream, checks that the board is still and in that position, and
  after the sixth fits a bias and a sensitivity per axis with the fit of
  ``calibrate static`` (:func:`fusion.calibration.fit_six_position`). The
  CAL_A* parameters are written in one step and persisted.

Anything wrong (moving, the wrong position, a fit that fails, a cancel, no
answer for :data:`ANSWER_TIMEOUT_S`) ends the calibration with a STATUSTEXT
that says why and a failed COMMAND_ACK, and changes nothing.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import AXES
from gateway.mavlink.calibration_params import MAX_TRIM_DEG
from gateway.mavlink.gyro_calibration import Exchange, StillWindow, mean_accel_g, motion
from gateway.mavlink.responder import Request
from gateway.peerlog import peer_log

log = logging.getLogger("imu-gateway")

MAV_CMD_ACCELCAL_VEHICLE_POS = 42429          # ardupilotmega.xml; not in the common dialect
ACCELCAL_VEHICLE_POS_SUCCESS = 16777215
ACCELCAL_VEHICLE_POS_FAILED = 16777216

LEVEL_SAMPLES_S = 1.0
POSITION_SAMPLES_S = 1.5
ANSWER_TIMEOUT_S = 60.0
# how far from the asked position a pose may be: ArduPilot asks within 20° but the level one
POSITION_TOLERANCE_DEG = 30.0

# ACCELCAL_VEHICLE_POS 1–6: the words ArduPilot asks with, and what a still accelerometer then reads
# (specific force, body FRD, g: the vehicle's "up")
POSITIONS = {
    1: ("level", (0.0, 0.0, -1.0)),
    2: ("on its LEFT side", (0.0, 1.0, 0.0)),
    3: ("on its RIGHT side", (0.0, -1.0, 0.0)),
    4: ("nose DOWN", (-1.0, 0.0, 0.0)),
    5: ("nose UP", (1.0, 0.0, 0.0)),
    6: ("on its BACK", (0.0, 0.0, 1.0)),
}


class LevelCalibration(Exchange):
    """Level horizon: the mounting trim that makes the still board's present attitude level."""

    name = "level horizon"

    def start(self, request: Request) -> None:
        self.hold_still(request, LEVEL_SAMPLES_S, self._level)

    def _level(self, _counts: list[Sequence[int]], samples: list[Sequence[float]]) -> None:
        import numpy as np

        from fusion.frames import accel_tilt_rad

        # the samples are trimmed by the present trim: undo it, the new one replaces it
        untrimmed = self.calibration().board.trim_matrix.T @ np.array(mean_accel_g(samples))
        roll, pitch = (math.degrees(a) for a in accel_tilt_rad(*untrimmed))
        if max(abs(roll), abs(pitch)) > MAX_TRIM_DEG:
            self.finish(f"level horizon refused: tilted roll {roll:.1f} pitch {pitch:.1f} deg (over "
                        f"{MAX_TRIM_DEG:g}): set MNT_AXES/SIGNS or place it level", False)
            return
        refused = self.store.set_all({"MNT_TRIM_ROLL": roll, "MNT_TRIM_PITCH": pitch})
        if refused:
            self.finish(f"level horizon failed: {refused}", False)
            return
        for name in ("MNT_TRIM_ROLL", "MNT_TRIM_PITCH"):
            self.broadcast_param(name)
        self.finish(f"Trim OK: roll {roll:.2f} pitch {pitch:.2f} deg", True)


class AccelCalibration(Exchange):
    """The six-position accelerometer calibration, driven by the ground station's answers."""

    name = "accelerometer calibration"

    position = 0                     # the position asked for (1–6), 0 before the first
    answer_deadline_s = math.inf
    volts: list = []                 # per position done: N×6 volts, board channels (a new list per run)

    def start(self, request: Request) -> None:
        self.request, self.position, self.volts = request, 0, []
        peer_log.info("calibration requested", "accelerometer calibration requested on %s", request.endpoint.url)
        self._ask(1)

    def _ask(self, position: int) -> None:
        self.position = position
        self.window = None
        self.answer_deadline_s = time.monotonic() + ANSWER_TIMEOUT_S
        self.say(f"Place vehicle {POSITIONS[position][0]} and press any key.")
        self._send_position(position)

    def _send_position(self, position: int) -> None:
        """ArduPilot's prompt for ground stations that answer with MAV_CMD_ACCELCAL_VEHICLE_POS."""
        request = self.request
        assert request is not None
        self.responder.reply(request, self.responder.mav.command_long_encode(
            *request.sender, MAV_CMD_ACCELCAL_VEHICLE_POS, 0, float(position), 0, 0, 0, 0, 0, 0))

    def answer(self, position: int) -> None:
        """The user says the vehicle is in ``position`` (an answer for another one is ignored)."""
        if not self.running or self.window is not None or position != self.position:
            return
        self.answer_deadline_s = math.inf
        self.window = StillWindow(self.pipeline, self.sample_rate_hz, POSITION_SAMPLES_S, self._collected,
                                  lambda why: self._fail(why))

    def cancel(self) -> None:
        if self.running:
            self._fail("cancelled")

    def poll(self) -> None:
        if not self.running:
            return
        if self.window is not None:
            self.window.poll()
        elif time.monotonic() > self.answer_deadline_s:
            self._fail(f"no answer in {ANSWER_TIMEOUT_S:g} s")

    def _fail(self, why: str) -> None:
        if self.window is not None:
            self.window.stop()
            self.window = None
        peer_log.warning("calibration position refused", "accelerometer calibration at position %d: %s",
                         self.position, why)
        self.say(why, mavlink.MAV_SEVERITY_WARNING)
        self._end("Calibration FAILED", False)

    def _end(self, text: str, ok: bool) -> None:
        """The final STATUSTEXT and COMMAND_ACK, and ArduPilot's final position (SUCCESS or FAILED)."""
        request = self.request
        assert request is not None
        self.finish(text, ok)
        self.responder.reply(request, self.responder.mav.command_long_encode(
            *request.sender, MAV_CMD_ACCELCAL_VEHICLE_POS, 0,
            float(ACCELCAL_VEHICLE_POS_SUCCESS if ok else ACCELCAL_VEHICLE_POS_FAILED), 0, 0, 0, 0, 0, 0))

    def _collected(self, counts: list[Sequence[int]], samples: list[Sequence[float]]) -> None:
        import numpy as np

        self.window = None
        moved = motion(samples)
        if moved:
            self._fail(moved)
            return
        words, up = POSITIONS[self.position]
        mean = np.array(mean_accel_g(samples))
        off_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(mean @ np.array(up)) / max(
            float(np.linalg.norm(mean)), 1e-9)))))
        if off_deg > POSITION_TOLERANCE_DEG:
            reads = " ".join(f"{v:+.2f}" for v in mean)
            self._fail(f"not {words}: {off_deg:.0f} deg off ({reads} g)")
            return
        self.volts.append(np.asarray(counts, dtype=float) * self.calibration().volts_per_count)
        if self.position < len(POSITIONS):
            self._ask(self.position + 1)
            return
        self._fit()

    def _fit(self) -> None:
        from fusion.calibration import CalibrationError, fit_six_position
        try:
            fit = fit_six_position(self.volts)
        except CalibrationError as exc:
            self._fail(str(exc))
            return
        values = {}
        for i, axis in enumerate(AXES):
            values[f"CAL_A{axis.upper()}_BIAS"] = float(fit.bias_v[i])
            values[f"CAL_A{axis.upper()}_K"] = float(fit.k[i])
        refused = self.store.set_all(values)
        if refused:
            self._fail(str(refused))
            return
        for name in values:
            self.broadcast_param(name)
        log.info("accelerometer calibration at %s: %s (RMS of |a| - 1 g: %s)", self.calibration().accel_range,
                 ", ".join(f"{name} {value:.4f}" for name, value in values.items()),
                 " ".join(f"{v:.4f}" for v in fit.rms_error_g))
        self.say("accel bias " + " ".join(f"{v:.4f}" for v in fit.bias_v) + " V")
        self.say("accel k " + " ".join(f"{v:.4f}" for v in fit.k) + " g/V")
        self._end("Calibration successful", True)
