"""Sensor boards: their calibration tables, mounting, and counts → SI.

A board file (YAML, see ``config/ts1.yaml``) holds, per axis,
``value = k * (volts - bias_v)`` for the gyro and for each accelerometer
g-select range, the ADC reference, and the mounting that maps board
channels to body FRD axes. :class:`Calibration` is one board at one range,
reduced to six multiply-adds per frame.

Files written by ``imu-gateway calibrate`` also carry a ``calibration_log``
(a list of runs: method, date, recordings, results) and, in an axis entry,
the residuals of the run that last wrote it (``rms_error_g``,
``rms_error_deg``, ``k_sd_dps_per_v``, ``bias_sd_v``); the loader keeps the
log and ignores the residuals.
"""

from __future__ import annotations

import copy
import datetime
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from fusion import validation as check
from fusion.yamlfile import parse_yaml, read_text, write_atomically

CHANNELS = ("ax", "ay", "az", "wx", "wy", "wz")
AXES = ("x", "y", "z")
ACCEL_RANGES = ("1.5g", "2g", "4g", "6g")
SHIPPED_BOARDS = ("ts1", "ts2")
STANDARD_GRAVITY_MS2 = 9.80665


class BoardError(check.InputError):
    """A board file that cannot be used, with the reason and the file named."""


@dataclass(frozen=True)
class AxisCalibration:
    """``value = k * (volts - bias_v)``: g for the accelerometer, °/s for the gyro."""

    bias_v: float
    k: float


@dataclass(frozen=True)
class Board:
    name: str
    source: str
    path: str
    vref_v: float
    adc_bits: int
    accel: dict[str, tuple[AxisCalibration, AxisCalibration, AxisCalibration]]
    gyro: tuple[AxisCalibration, AxisCalibration, AxisCalibration]
    # mounting[i] = (board axis index, sign) feeding body axis i
    mounting: tuple[tuple[int, int], tuple[int, int], tuple[int, int]] = ((0, 1), (1, 1), (2, 1))
    # what ``imu-gateway calibrate`` did to this file, oldest first (method, date, recordings, results)
    calibration_log: tuple[dict, ...] = ()
    # the gyros' rated full scale (°/s); None where the board file does not say
    gyro_range_dps: float | None = None
    # (roll, pitch) of the mounted board in the vehicle, deg, taken out after the mounting so that a
    # level vehicle reads level (a ground station's "level horizon", the MNT_TRIM_* parameters)
    level_trim_deg: tuple[float, float] = (0.0, 0.0)

    def calibration(self, accel_range: str) -> "Calibration":
        if accel_range not in self.accel:
            have = ", ".join(self.accel) or "none"
            raise BoardError(
                f"board {self.name} ({self.path}): accelerometer range {accel_range!r} "
                f"is not calibrated in this file (it has: {have})"
            )
        return Calibration(self, accel_range)

    @property
    def mounting_matrix(self) -> np.ndarray:
        """3×3 signed permutation: body = M @ board."""
        m = np.zeros((3, 3))
        for body_axis, (board_axis, sign) in enumerate(self.mounting):
            m[body_axis, board_axis] = sign
        return m

    @property
    def trim_matrix(self) -> np.ndarray:
        """3×3 rotation: vehicle = T @ (mounted board); the identity without a level trim."""
        roll, pitch = np.radians(self.level_trim_deg)
        sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
        # the body-to-level rotation of an attitude (roll, pitch, yaw 0): the trimmed board reads level
        return np.array([[cp, sr * sp, cr * sp], [0.0, cr, -sr], [-sp, sr * cp, cr * cp]])

    @property
    def body_matrix(self) -> np.ndarray:
        """body = T @ M @ board: the mounting, then the level trim."""
        return self.trim_matrix @ self.mounting_matrix


class Calibration:
    """One board at one accelerometer range: raw counts → body-frame g and °/s.

    The per-frame path (:meth:`apply`) is six scalar multiply-adds with the
    mounting folded in: a numpy version of the same (kept as
    :meth:`apply_reference` and checked against it in the tests) costs
    ~10 µs a frame in array set-up, this ~1 µs.
    """

    def __init__(self, board: Board, accel_range: str) -> None:
        self.board = board
        self.accel_range = accel_range
        self.volts_per_count = board.vref_v / (1 << board.adc_bits)
        axes = board.accel[accel_range] + board.gyro
        self.bias_v = np.array([a.bias_v for a in axes])
        self.k = np.array([a.k for a in axes])
        src, scale, offset = [], [], []
        for group in (0, 3):
            for board_axis, sign in board.mounting:
                ch = group + board_axis
                src.append(ch)
                scale.append(sign * self.k[ch] * self.volts_per_count)
                offset.append(sign * self.k[ch] * self.bias_v[ch])
        self._src = tuple(src)
        self._scale = tuple(float(s) for s in scale)
        self._offset = tuple(float(o) for o in offset)
        # a level trim turns each sample by a fixed rotation after the mounting: nine more
        # multiply-adds a group, paid only by a trimmed board
        self._trim: tuple[float, ...] | None = None
        if board.level_trim_deg != (0.0, 0.0):
            self._trim = tuple(float(v) for v in board.trim_matrix.ravel())
            self.apply = self._apply_trimmed  # type: ignore[method-assign]

    def apply(self, counts: Sequence[int]) -> tuple[float, float, float, float, float, float]:
        """Counts (ax..wz, board order) → (ax, ay, az in g; wx, wy, wz in °/s), body FRD."""
        s0, s1, s2, s3, s4, s5 = self._src
        k0, k1, k2, k3, k4, k5 = self._scale
        o0, o1, o2, o3, o4, o5 = self._offset
        return (
            counts[s0] * k0 - o0, counts[s1] * k1 - o1, counts[s2] * k2 - o2,
            counts[s3] * k3 - o3, counts[s4] * k4 - o4, counts[s5] * k5 - o5,
        )

    def _apply_trimmed(self, counts: Sequence[int]) -> tuple[float, float, float, float, float, float]:
        return self._turn(Calibration.apply(self, counts))

    def _turn(self, sample: Sequence[float]) -> tuple[float, float, float, float, float, float]:
        """The level trim's rotation on a mounted sample (both groups)."""
        assert self._trim is not None
        t0, t1, t2, t3, t4, t5, t6, t7, t8 = self._trim
        ax, ay, az, wx, wy, wz = sample
        return (t0 * ax + t1 * ay + t2 * az, t3 * ax + t4 * ay + t5 * az, t6 * ax + t7 * ay + t8 * az,
                t0 * wx + t1 * wy + t2 * wz, t3 * wx + t4 * wy + t5 * wz, t6 * wx + t7 * wy + t8 * wz)

    def apply_values(self, values: Sequence[float]) -> tuple[float, ...]:
        """Protocol-2 values, calibrated on board (g, °/s, board axes) → body FRD."""
        out = []
        for group in (0, 3):
            for board_axis, sign in self.board.mounting:
                out.append(sign * values[group + board_axis])
        return self._turn(out) if self._trim is not None else tuple(out)

    def apply_reference(self, counts: np.ndarray) -> np.ndarray:
        """The same as :meth:`apply` in matrix form, for N×6 arrays of counts."""
        volts = np.asarray(counts, dtype=float) * self.volts_per_count
        board_units = self.k * (volts - self.bias_v)
        m = self.board.body_matrix
        return np.hstack([board_units[..., :3] @ m.T, board_units[..., 3:] @ m.T])

    def counts_from_body(self, accel_g: np.ndarray, rate_dps: np.ndarray) -> np.ndarray:
        """Inverse calibration (N×3 body g and °/s → N×6 counts), for the simulator.

        Rounds to the nearest count and clips to the ADC's range, as the real
        converter does.
        """
        m = self.board.body_matrix
        board_units = np.hstack([np.asarray(accel_g) @ m, np.asarray(rate_dps) @ m])
        volts = board_units / self.k + self.bias_v
        full_scale = (1 << self.board.adc_bits) - 1
        return np.clip(np.rint(volts / self.volts_per_count), 0, full_scale).astype(np.int64)


# Keys of a board file and of its axis entries; an axis entry may also hold the residuals of the
# calibration run that last wrote it, which the loader keeps but does not use.
BOARD_KEYS = ("name", "source", "vref_v", "adc_bits", "gyro_range_dps", "mounting", "accel", "gyro",
              "calibration_log")
RESIDUAL_KEYS = ("rms_error_g", "rms_error_deg", "k_sd_dps_per_v", "bias_sd_v")


def _axis(entry: Any, where: str, k_key: str) -> AxisCalibration:
    if not isinstance(entry, dict) or "bias_v" not in entry or k_key not in entry:
        raise BoardError(f"{where}: expected {{bias_v: VOLTS, {k_key}: NUMBER}}, got {entry!r}")
    check.known_keys(entry, ("bias_v", k_key, *RESIDUAL_KEYS), where, error=BoardError)
    bias = check.number(entry["bias_v"], f"{where}.bias_v", error=BoardError)
    k = check.number(entry[k_key], f"{where}.{k_key}", error=BoardError)
    if k == 0:
        raise BoardError(f"{where}.{k_key}: expected a number other than 0, got 0")
    return AxisCalibration(bias, k)


def _triple(entry: Any, where: str, k_key: str) -> tuple[AxisCalibration, AxisCalibration, AxisCalibration]:
    if not isinstance(entry, dict):
        raise BoardError(f"{where}: expected a mapping with x, y and z, got {entry!r}")
    missing = [a for a in AXES if a not in entry]
    if missing:
        raise BoardError(f"{where}: axis {', '.join(missing)} missing")
    check.known_keys(entry, AXES, where, error=BoardError)
    x, y, z = (_axis(entry[a], f"{where}.{a}", k_key) for a in AXES)
    return x, y, z


def _mounting(entry: Any, where: str) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    if entry is None:
        return ((0, 1), (1, 1), (2, 1))
    if not isinstance(entry, dict) or set(entry) != set(AXES):
        raise BoardError(f"{where}: expected {{x: +x, y: +y, z: +z}} (body axis: signed board axis), got {entry!r}")
    out = []
    for body_axis in AXES:
        text = str(entry[body_axis]).strip()
        sign = -1 if text.startswith("-") else 1
        name = text.lstrip("+-")
        if name not in AXES:
            raise BoardError(f"{where}.{body_axis}: {text!r} is not one of +x, -x, +y, -y, +z, -z")
        out.append((AXES.index(name), sign))
    if sorted(a for a, _ in out) != [0, 1, 2]:
        raise BoardError(f"{where}: each board axis must be used once, got {entry!r}")
    return out[0], out[1], out[2]


def _calibration_log(entry: Any, where: str) -> tuple[dict, ...]:
    if entry is None:
        return ()
    if not isinstance(entry, list) or not all(isinstance(e, dict) for e in entry):
        raise BoardError(f"{where}: expected a list of mappings (one per calibration run), got {entry!r}")
    return tuple(entry)


def board_from_dict(data: Any, path: str) -> Board:
    """Validate a parsed board file; every error names the file and the key."""
    if not isinstance(data, dict):
        raise BoardError(f"board file {path}: expected a mapping at the top level")
    check.known_keys(data, BOARD_KEYS, f"board file {path}", error=BoardError)
    for key in ("name", "source", "accel", "gyro"):
        if key not in data:
            raise BoardError(f"board file {path}: key {key!r} missing")
    accel = data["accel"]
    if not isinstance(accel, dict) or not accel:
        raise BoardError(f"board file {path}: 'accel' must map ranges ({', '.join(ACCEL_RANGES)}) to axes")
    ranges = {}
    for rng, entry in accel.items():
        if str(rng) not in ACCEL_RANGES:
            raise BoardError(f"board file {path}: accel range {rng!r} is not one of {', '.join(ACCEL_RANGES)}")
        ranges[str(rng)] = _triple(entry, f"board file {path}: accel.{rng}", "k_g_per_v")
    vref = check.number(data.get("vref_v", 3.3), f"board file {path}: vref_v (V)", high=10, above=0, error=BoardError)
    bits = check.whole_number(data.get("adc_bits", 12), f"board file {path}: adc_bits", 1, 16, error=BoardError)
    return Board(
        name=check.text(data["name"], f"board file {path}: name", "the board's name", error=BoardError),
        source=check.text(data["source"], f"board file {path}: source", "where the calibration comes from",
                          error=BoardError).strip(),
        path=path,
        vref_v=vref,
        adc_bits=bits,
        accel=ranges,
        gyro=_triple(data["gyro"], f"board file {path}: gyro", "k_dps_per_v"),
        mounting=_mounting(data.get("mounting"), f"board file {path}: mounting"),
        calibration_log=_calibration_log(data.get("calibration_log"), f"board file {path}: calibration_log"),
        gyro_range_dps=_positive_or_none(data.get("gyro_range_dps"), f"board file {path}: gyro_range_dps"),
    )


def _positive_or_none(entry: Any, where: str) -> float | None:
    return None if entry is None else check.number(entry, where, above=0, error=BoardError)


def load_board(name_or_path: str) -> Board:
    """``ts1``/``ts2`` (shipped in ``config/``) or the path of a board YAML file."""
    return board_from_dict(*read_board_data(name_or_path))


def read_board_data(name_or_path: str) -> tuple[Any, str]:
    """The parsed YAML of a board file as it stands, and its path, before validation.

    Calibration tools update this mapping rather than a :class:`Board`, so keys
    the loader does not use (comments aside) survive a rewrite.
    """
    if name_or_path.lower() in SHIPPED_BOARDS:
        ref = resources.files("fusion") / "board-files" / f"{name_or_path.lower()}.yaml"
        text, path = ref.read_text(encoding="utf-8"), f"config/{name_or_path.lower()}.yaml"
    else:
        p = Path(name_or_path)
        if not p.is_file():
            raise BoardError(
                f"unknown board {name_or_path!r}: not one of {', '.join(SHIPPED_BOARDS)} and no such file"
            )
        path = str(p)
        text = read_text(p, f"board file {path}", BoardError)
    return parse_yaml(text, f"board file {path}", BoardError), path


def write_board_data(path: str, data: dict) -> Board:
    """Validate ``data`` as :func:`load_board` would, then write it to ``path`` whole.

    A file that would not load is never written; the YAML goes to a temporary
    file beside ``path`` and replaces it in one rename, so an interrupted
    write leaves the old board file intact.
    """
    board = board_from_dict(data, path)
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True, width=100)
    try:
        write_atomically(path, text)
    except OSError as exc:
        raise BoardError(f"board file {path}: cannot write ({exc.strerror})") from None
    return board


# What the gateway applies of an axis entry; every other key is a residual of the run that wrote it.
CALIBRATION_KEYS = ("bias_v", "k_g_per_v", "k_dps_per_v")
_LOG_NOTE = "updated by imu-gateway calibrate (see calibration_log)"


class BoardEdit:
    """A board file being updated by a calibration run: axes replaced, the run logged, the rest kept.

    Starts from a shipped board or a file (``start``); ``write`` validates the
    result as ``load_board`` would and writes it whole, so a calibration that
    would leave an unloadable file is refused and the old file stays.
    """

    def __init__(self, start: str) -> None:
        raw, self.start_path = read_board_data(start)
        self.start: Board = board_from_dict(raw, self.start_path)
        self.data: dict[str, Any] = copy.deepcopy(raw)

    def set_axis(self, group: str, axis: str, values: dict[str, float], accel_range: str | None = None) -> None:
        """Write one axis's entry: the given keys, and the bias or k this run did not fit.

        Residuals from earlier runs are dropped, so an entry's residuals always
        describe the run that last wrote it; the calibration log keeps them all.
        """
        table = self.data["gyro"] if group == "gyro" else self.data["accel"].setdefault(accel_range, {})
        old = table.get(axis) if isinstance(table.get(axis), dict) else {}
        entry = {key: old[key] for key in CALIBRATION_KEYS if key in old}
        entry.update({key: float(f"{value:.6g}") for key, value in values.items()})
        table[axis] = entry

    def write(self, path: str, method: str, recordings: Sequence[str], results: dict[str, Any]) -> Board:
        """Log the run (method, UTC date, recordings, results) in the file and write it to ``path``."""
        entry = {
            "method": method,
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "recordings": [os.path.abspath(p) for p in recordings],
            "started_from": self.start_path,
            **yaml_plain(results),
        }
        log = self.data.get("calibration_log")
        self.data["calibration_log"] = (log if isinstance(log, list) else []) + [entry]
        if _LOG_NOTE not in str(self.data.get("source", "")):
            self.data["source"] = f"{self.data.get('source', '')}; {_LOG_NOTE}".lstrip("; ")
        return write_board_data(path, self.data)


def yaml_plain(value: Any) -> Any:
    """Results as YAML-safe builtins, numbers to six significant digits."""
    if isinstance(value, dict):
        return {str(k): yaml_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [yaml_plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(f"{value:.6g}")
    if isinstance(value, np.integer):
        return int(value)
    return value
