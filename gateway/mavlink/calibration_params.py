"""CAL_* and MNT_* parameters: the board's calibration and its mounting in the vehicle, live.

Each value reads and replaces the pipeline's Calibration (docs/conventions.md, 4. Calibration, says
what bias and k mean); a ground station changes them one at a time, so every single change is a valid
calibration.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from fusion.boards import AXES, Board, Calibration
from gateway.mavlink.parameters import INT32, REAL32, Param

# a level trim corrects a board mounted a little off level, as ArduPilot's AHRS_TRIM (±10°); more is a
# mounting to fix with MNT_AXES/MNT_SIGNS
MAX_TRIM_DEG = 10.0

# mounting as two integers a ground station can set one at a time: each value
# of either is a valid mounting, so no intermediate state is ever refused
MOUNT_PERMUTATIONS = (123, 132, 213, 231, 312, 321)


class CalibrationParams:
    """CAL_* and MNT_* parameters over a replaceable Calibration (the pipeline reads it per frame)."""

    def __init__(self, calibration: Calibration, install: Callable[[Calibration], None]) -> None:
        self.calibration = calibration
        self._install = install

    def _rebuild(self, **changes: Any) -> None:
        cal = self.calibration
        board: Board = dataclasses.replace(cal.board, **changes)
        self.calibration = board.calibration(cal.accel_range)
        self._install(self.calibration)

    def _axis_param(self, channel: int, field: str) -> Param:
        sensor = "A" if channel < 3 else "W"
        axis = AXES[channel % 3]
        unit = "V" if field == "bias_v" else ("g/V" if channel < 3 else "deg/s/V")

        def get() -> float:
            return getattr(self._triple(channel)[channel % 3], field)

        def apply(value: float) -> None:
            if field == "k" and value == 0:
                raise ValueError("k must not be zero")
            triple = list(self._triple(channel))
            triple[channel % 3] = dataclasses.replace(triple[channel % 3], **{field: value})
            if channel < 3:
                self._rebuild(accel={**self.calibration.board.accel, self.calibration.accel_range: tuple(triple)})
            else:
                self._rebuild(gyro=tuple(triple))

        what = "accelerometer" if channel < 3 else "gyro"
        doc = (f"{what} {axis} zero-{'g' if channel < 3 else 'rate'} voltage" if field == "bias_v"
               else f"{what} {axis} scale: value = k * (volts - bias)")
        lo, hi = (0.0, self.calibration.board.vref_v) if field == "bias_v" else (-1e5, 1e5)
        name = f"CAL_{sensor}{axis.upper()}_{'BIAS' if field == 'bias_v' else 'K'}"
        return Param(name, REAL32, unit, doc, get, apply, lo, hi, group="range" if channel < 3 else "board")

    def _triple(self, channel: int):
        cal = self.calibration
        return cal.board.accel[cal.accel_range] if channel < 3 else cal.board.gyro

    def params(self) -> list[Param]:
        out = [self._axis_param(ch, field) for ch in range(6) for field in ("bias_v", "k")]
        out.append(Param("CAL_ACC_RANGE_G", REAL32, "g", "accelerometer g-select range in use (--accel-range)",
                         lambda: float(self.calibration.accel_range.rstrip("g")), None))
        out.append(Param("MNT_AXES", INT32, "", "body x, y, z from board axes, digit per axis: 123 as is, 213 "
                         "swaps x and y", self._get_axes, self._set_axes, 123, 321, group="board",
                         values=tuple((p, "body x, y, z = board " + ", ".join(AXES[int(d) - 1] for d in str(p)))
                                      for p in MOUNT_PERMUTATIONS)))
        out.append(Param("MNT_SIGNS", INT32, "", "body axes negated: bit 0, 1, 2 for x, y, z", self._get_signs,
                         self._set_signs, 0, 7, group="board",
                         bits=tuple((i, f"body {axis} negated") for i, axis in enumerate(AXES))))
        out += [self._trim_param(i, angle) for i, angle in enumerate(("ROLL", "PITCH"))]
        return out

    def _trim_param(self, index: int, angle: str) -> Param:
        def get() -> float:
            return self.calibration.board.level_trim_deg[index]

        def apply(value_deg: float) -> None:
            trim = list(self.calibration.board.level_trim_deg)
            trim[index] = float(value_deg)
            self._rebuild(level_trim_deg=(trim[0], trim[1]))

        return Param(f"MNT_TRIM_{angle}", REAL32, "deg", f"{angle.lower()} of the board in the vehicle, taken "
                     "out so a level vehicle reads level (set by the ground station's level horizon)",
                     get, apply, -MAX_TRIM_DEG, MAX_TRIM_DEG, group="board")

    def _get_axes(self) -> float:
        a = [board_axis + 1 for board_axis, _ in self.calibration.board.mounting]
        return float(a[0] * 100 + a[1] * 10 + a[2])

    def _get_signs(self) -> float:
        return float(sum(1 << i for i, (_, sign) in enumerate(self.calibration.board.mounting) if sign < 0))

    def _set_axes(self, value: float) -> None:
        if int(value) not in MOUNT_PERMUTATIONS:
            raise ValueError(f"{int(value)} is not one of {', '.join(map(str, MOUNT_PERMUTATIONS))}")
        digits = [int(d) - 1 for d in str(int(value))]
        signs = [sign for _, sign in self.calibration.board.mounting]
        self._rebuild(mounting=tuple(zip(digits, signs, strict=True)))

    def _set_signs(self, value: float) -> None:
        bits = int(value)
        axes = [axis for axis, _ in self.calibration.board.mounting]
        self._rebuild(mounting=tuple((axis, -1 if bits >> i & 1 else 1) for i, axis in enumerate(axes)))
