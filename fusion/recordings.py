"""Recordings with a reference orientation, as evaluation trials: BROAD ``.mat`` files and reference CSVs.

A :class:`ReferenceTrial` holds what a real IMU measured, in physical units
and body FRD (specific force in g, rates in °/s), with the true gravity
direction in body axes (the heading-free part of the reference). The
evaluation turns it into a board's 12-bit counts (:meth:`ReferenceTrial.counts`)
and runs those through the gateway's own decode → calibrate → estimate path.

BROAD — D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for
Robust Inertial Orientation Estimation", Data 6 (7), 2021,
doi:10.3390/data6070072, CC BY 4.0 — stores accelerometer (m/s²) and gyro
(rad/s) in a z-up sensor frame and the optical orientation as a quaternion,
sensor → ENU. Negating y and z of both sensors gives body FRD; the reference
goes the same way.
"""

from __future__ import annotations

import csv
import functools
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

from fusion.boards import STANDARD_GRAVITY_MS2, Calibration
from fusion.validation import InputError
from fusion.yamlfile import read_text

G_MS2 = STANDARD_GRAVITY_MS2
BROAD_CITATION = ("BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, Data 6 (7) 2021, "
                  "doi:10.3390/data6070072, CC BY 4.0")
# body FRD = BROAD's z-up sensor frame turned 180° about x
_SENSOR_TO_BODY = np.diag([1.0, -1.0, -1.0])
# NED from ENU: north = y, east = x, down = −z
_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# CSV columns: time, the six channels (body FRD, g and °/s), then a quaternion or roll/pitch
CSV_CHANNELS = ("t_s", "ax_g", "ay_g", "az_g", "wx_dps", "wy_dps", "wz_dps")
CSV_QUATERNION = ("qw", "qx", "qy", "qz")
CSV_TILT = ("roll_deg", "pitch_deg")
CSV_SCORED = "scored"
# a Blackbird flight CSV: SI units, the IMU frame already FRD, truth IMU → a z-up world frame
BLACKBIRD_CHANNELS = ("t_s", "acc_x_mps2", "acc_y_mps2", "acc_z_mps2", "gyr_x_rps", "gyr_y_rps", "gyr_z_rps")
BLACKBIRD_QUATERNION = ("q_w", "q_x", "q_y", "q_z")
BLACKBIRD_CITATION = ("Blackbird: A. Antonini, W. Guerra, V. Murali, T. Sayre-McCord, S. Karaman, IJRR 39 (10-11) "
                      "2020, MIT licence; processed release of G. Cioffi et al., RA-L 2023")
_Z_UP_TO_NED = np.diag([1.0, -1.0, -1.0])
FLIGHT_WARMUP_S = 5.0           # a flight without a still start is scored after this


class RecordingError(InputError):
    """A recording that cannot be read as a trial; the message names the file and what is wrong."""


Reader = TypeVar("Reader", bound=Callable[..., "ReferenceTrial"])


def trial_reader(kind: str) -> Callable[[Reader], Reader]:
    """Wrap a reader of ``kind`` files (its first argument the path) in the common error path: whatever
    the bytes, it returns a trial or raises one line of :class:`RecordingError` naming the file."""
    def wrap(read: Reader) -> Reader:
        @functools.wraps(read)
        def reading(path: str | Path, *args: Any, **kwargs: Any) -> ReferenceTrial:
            try:
                with np.errstate(all="ignore"):
                    return read(path, *args, **kwargs)
            except RecordingError:
                raise
            except (ValueError, TypeError, IndexError, KeyError, AttributeError, OverflowError) as exc:
                # a file a parser half-understood: its arrays have the wrong shapes, types or sizes
                why = " ".join(str(exc).split())[:200]
                raise RecordingError(f"{path}: not readable as {kind} ({type(exc).__name__}: {why})") from None
        return reading  # type: ignore[return-value]
    return wrap


@dataclass
class ReferenceTrial:
    """A recording (or a simulated flight) with its truth, in physical units, body FRD."""

    name: str
    rate_hz: float
    t_s: np.ndarray            # N
    accel_g: np.ndarray        # N×3 specific force
    gyro_dps: np.ndarray       # N×3 body rates as the gyro reads them
    down_body: np.ndarray      # N×3 unit gravity direction in body axes (NaN: no reference)
    yaw_deg: np.ndarray        # N reference yaw (NaN: none); its zero is arbitrary
    scored: np.ndarray         # N bool: where errors count (BROAD: the movement phase)
    still_s: float             # length of the still start (0: none), where peers take their gyro bias
    source: str = ""           # citation of the data, for tables and figures

    def counts(self, calibration: Calibration) -> np.ndarray:
        """N×6 ADC counts the board would read, board order (its inverse calibration, rounded and clipped)."""
        return calibration.counts_from_body(self.accel_g, self.gyro_dps)

    @property
    def reference_tilt_deg(self) -> np.ndarray:
        """N×2 roll and pitch (°) of the reference gravity direction, as :func:`tilt_from_down`."""
        return np.degrees(tilt_from_down(self.down_body))


def started_in_motion(trial: ReferenceTrial) -> ReferenceTrial:
    """The trial from the end of its still start on, scored after :data:`FLIGHT_WARMUP_S`: a recording that
    begins in motion, with no still period to give the gyro bias first (BROAD's trials all start still)."""
    keep = trial.t_s >= trial.still_s
    t_s = trial.t_s[keep] - trial.t_s[keep][0]
    return replace(trial, name=f"{trial.name} started in motion", t_s=t_s, accel_g=trial.accel_g[keep],
                   gyro_dps=trial.gyro_dps[keep], down_body=trial.down_body[keep], yaw_deg=trial.yaw_deg[keep],
                   scored=trial.scored[keep] & (t_s >= FLIGHT_WARMUP_S), still_s=0.0)


def tilt_from_down(down_body: np.ndarray) -> np.ndarray:
    """N×2 ZYX roll, pitch (rad) of the unit down vectors in body axes (the third row of body → NED)."""
    d = np.asarray(down_body, dtype=float)
    return np.stack([np.arctan2(d[:, 1], d[:, 2]), np.arctan2(-d[:, 0], np.hypot(d[:, 1], d[:, 2]))], axis=1)


def down_from_tilt(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    """N×3 unit down vectors in body axes for ZYX roll and pitch (rad)."""
    cp = np.cos(pitch_rad)
    return np.stack([-np.sin(pitch_rad), cp * np.sin(roll_rad), cp * np.cos(roll_rad)], axis=1)


def _rotation_matrices(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (quat_wxyz[:, i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def _down_and_yaw(body_to_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Down in body axes (third row) and ZYX yaw (°, starting at 0 where first known) of N rotations."""
    down = body_to_ned[:, 2, :]
    yaw = np.degrees(np.arctan2(body_to_ned[:, 1, 0], body_to_ned[:, 0, 0]))
    known = np.flatnonzero(np.isfinite(yaw))
    if len(known):
        yaw = yaw - yaw[known[0]]
    return down, yaw


def _still_start_s(scored: np.ndarray, rate_hz: float) -> float:
    moving = np.flatnonzero(scored)
    return float(moving[0] / rate_hz) if len(moving) else len(scored) / rate_hz


@trial_reader("a BROAD trial (.mat)")
def read_broad(path: str | Path) -> ReferenceTrial:
    """One BROAD trial (``.mat``) in body FRD; scored over its ``movement`` phase where the cameras saw it."""
    from scipy.io import loadmat
    path = Path(path)
    try:
        data = loadmat(str(path))
    except Exception as exc:  # scipy's MATLAB parser raises many kinds of error on damaged files
        why = " ".join(str(exc).split())[:200]
        raise RecordingError(f"{path}: not a readable MATLAB file ({why})") from None
    missing = [k for k in ("imu_acc", "imu_gyr", "opt_quat", "movement", "sampling_rate") if k not in data]
    if missing:
        raise RecordingError(f"{path}: not a BROAD trial, {', '.join(missing)} missing")
    rate_hz = float(np.asarray(data["sampling_rate"]).ravel()[0])
    accel_g = np.asarray(data["imu_acc"], dtype=float) @ _SENSOR_TO_BODY / G_MS2
    gyro_dps = np.degrees(np.asarray(data["imu_gyr"], dtype=float) @ _SENSOR_TO_BODY)
    quat = np.asarray(data["opt_quat"], dtype=float)
    body_to_ned = _ENU_TO_NED @ _rotation_matrices(quat) @ _SENSOR_TO_BODY
    down, yaw = _down_and_yaw(body_to_ned)
    movement = np.asarray(data["movement"]).ravel().astype(bool)
    scored = movement & np.isfinite(down).all(axis=1)
    n = len(accel_g)
    return ReferenceTrial(path.stem, rate_hz, np.arange(n) / rate_hz, accel_g, gyro_dps, down, yaw, scored,
                          _still_start_s(movement, rate_hz), BROAD_CITATION)


def _read_csv(path: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    """The header and the columns of a numeric CSV."""
    rows = list(csv.reader(read_text(path, str(path), RecordingError).splitlines()))
    if len(rows) < 3:
        raise RecordingError(f"{path}: expected a header row and at least two samples")
    header = [h.strip() for h in rows[0]]
    try:
        values = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
    except ValueError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    if values.shape[1] != len(header):
        raise RecordingError(f"{path}: {values.shape[1]} columns per row, the header names {len(header)}")
    col = {name: values[:, i] for i, name in enumerate(header)}
    if not (np.diff(col[header[0]]) > 0).all():
        raise RecordingError(f"{path}: {header[0]} must increase")
    return header, col


@trial_reader("a reference CSV")
def read_reference_csv(path: str | Path) -> ReferenceTrial:
    """A CSV with a header: ``t_s``, ``ax_g`` … ``wz_dps`` (body FRD), then ``qw qx qy qz`` (body → NED)
    or ``roll_deg pitch_deg``, optionally ``scored`` (1 where errors count; default everywhere after
    the still start, which is the samples before the first motion of more than 10 °/s).
    A Blackbird flight CSV (:data:`BLACKBIRD_CHANNELS`) is read by :func:`read_blackbird`."""
    path = Path(path)
    header, col = _read_csv(path)
    if all(c in header for c in (*BLACKBIRD_CHANNELS, *BLACKBIRD_QUATERNION)):
        return _blackbird_trial(path, col)
    missing = [c for c in CSV_CHANNELS if c not in header]
    has_quat = all(c in header for c in CSV_QUATERNION)
    if missing or not (has_quat or all(c in header for c in CSV_TILT)):
        raise RecordingError(f"{path}: header needs {', '.join(CSV_CHANNELS)} and either "
                             f"{', '.join(CSV_QUATERNION)} or {', '.join(CSV_TILT)}"
                             + (f" ({', '.join(missing)} missing)" if missing else ""))
    t = col["t_s"]
    rate_hz = (len(t) - 1) / (t[-1] - t[0])
    accel = np.stack([col[c] for c in CSV_CHANNELS[1:4]], axis=1)
    gyro = np.stack([col[c] for c in CSV_CHANNELS[4:7]], axis=1)
    if has_quat:
        quat = np.stack([col[c] for c in CSV_QUATERNION], axis=1)
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        down, yaw = _down_and_yaw(_rotation_matrices(quat))
    else:
        down = down_from_tilt(np.radians(col["roll_deg"]), np.radians(col["pitch_deg"]))
        yaw = np.full(len(t), np.nan)
    if CSV_SCORED in col:
        scored = col[CSV_SCORED] > 0.5
        still_s = _still_start_s(scored, rate_hz)
    else:
        moving = np.flatnonzero(np.abs(gyro - gyro[: max(1, int(rate_hz))].mean(axis=0)).max(axis=1) > 10.0)
        still_s = float(t[moving[0]] - t[0]) if len(moving) else 0.0
        scored = t - t[0] >= still_s
    scored &= np.isfinite(down).all(axis=1)
    return ReferenceTrial(path.stem, float(rate_hz), t - t[0], accel, gyro, down, yaw, scored, still_s)


@trial_reader("a Blackbird flight CSV")
def read_blackbird(path: str | Path) -> ReferenceTrial:
    """A Blackbird flight CSV (SI units, IMU frame already FRD, truth IMU → z-up world).

    Airborne throughout: no still start; scored after :data:`FLIGHT_WARMUP_S`.
    """
    path = Path(path)
    header, col = _read_csv(path)
    missing = [c for c in (*BLACKBIRD_CHANNELS, *BLACKBIRD_QUATERNION) if c not in header]
    if missing:
        raise RecordingError(f"{path}: not a Blackbird flight CSV, {', '.join(missing)} missing")
    return _blackbird_trial(path, col)


def _blackbird_trial(path: Path, col: dict[str, np.ndarray]) -> ReferenceTrial:
    t = col["t_s"] - col["t_s"][0]
    rate_hz = (len(t) - 1) / t[-1]
    accel_g = np.stack([col[c] for c in BLACKBIRD_CHANNELS[1:4]], axis=1) / G_MS2
    gyro_dps = np.degrees(np.stack([col[c] for c in BLACKBIRD_CHANNELS[4:7]], axis=1))
    quat = np.stack([col[c] for c in BLACKBIRD_QUATERNION], axis=1)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    # z-up world → a NED of the same (arbitrary) heading: 180° about x
    down, yaw = _down_and_yaw(_Z_UP_TO_NED @ _rotation_matrices(quat))
    scored = (t >= FLIGHT_WARMUP_S) & np.isfinite(down).all(axis=1)
    return ReferenceTrial(path.stem, float(rate_hz), t, accel_g, gyro_dps, down, yaw, scored, 0.0,
                          BLACKBIRD_CITATION)


def read_trials(paths: list[str]) -> list[ReferenceTrial]:
    """Each path a BROAD ``.mat``, a reference ``.csv`` or a folder of them (sorted by name)."""
    files: list[Path] = []
    for text in paths:
        p = Path(text)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in (".mat", ".csv"))
            if not found:
                raise RecordingError(f"{p}: no .mat or .csv recordings in this folder")
            files += found
        elif p.exists():
            files.append(p)
        else:
            raise RecordingError(f"{p}: no such file or folder")
    out = []
    for f in files:
        if f.suffix.lower() == ".mat":
            out.append(read_broad(f))
        elif f.suffix.lower() == ".csv":
            out.append(read_reference_csv(f))
        else:
            raise RecordingError(f"{f}: expected a BROAD .mat or a reference .csv")
    return out


def inclination_error_deg(down_true: np.ndarray, down_est: np.ndarray) -> np.ndarray:
    """N angles (°) between true and estimated gravity directions: BROAD's heading-free error."""
    cross = np.linalg.norm(np.cross(down_true, down_est), axis=1)
    dot = np.einsum("ij,ij->i", down_true, down_est)
    return np.degrees(np.arctan2(cross, dot))
