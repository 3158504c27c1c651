"""Calibration from recordings: the report's methods and the six-position tumble (docs/conventions.md §4).

Everything here works on arrays of volts (one channel, or N×3 for the
accelerometer) and sample times, so it does not care which file format a
recording came in. Each calibrator returns ``value = k * (volts - bias_v)``
per axis, as the board files store it.

- :func:`fit_potentiometer`, :class:`RigAccelProblem`, :class:`RigGyroProblem`:
  the report's final method, a potentiometer on a 1-DOF rig as the reference.
- :func:`fit_sensitivity_bias`: bias by g-select sensitivity variation (docs/calibration.md §2).
- :func:`fit_six_position`: bias and scale so that |a| = 1 g in six still poses.

Rig angle conventions (docs/conventions.md §3, body FRD, specific force): the rig angle θ is
positive pitch for ``ax`` and ``wy`` (nose up), positive roll for ``ay`` and
``wx`` (right side down), positive yaw for ``wz``, and any tilt from level for
``az``. The accelerometer then reads ``ax = sin θ``, ``ay = −sin θ``,
``az = −cos θ`` (g), so the sensor-derived angles are the report's, with this
project's signs: ``asin(ax)``, ``asin(−ay)``, ``acos(−az)``.

scipy is imported by the functions that use it: importing it whole costs about a second, which
every command and test that only needs this module's constants or ``smooth`` would pay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fusion.boards import ACCEL_RANGES, AXES

# MMA7260Q datasheet sensitivity at each g-select range, V/g (docs/conventions.md §1).
ACCEL_SENSITIVITY_V_PER_G = {"1.5g": 0.800, "2g": 0.600, "4g": 0.300, "6g": 0.200}
# The report smooths the reference with a 21-sample centred moving average (docs/conventions.md §4).
REFERENCE_SMOOTHING_SAMPLES = 21
# Rig samples where the angle function is this steep or steeper are left out
# of the fit: noise through asin near ±90° (acos near 0° and 180°) is
# rectified into a bias of the angle, which would pull (bias, k) away.
_MAX_ANGLE_SLOPE_DEG = 75.0
# A plateau of the potentiometer: the smoothed reference moves slower than
# this over at least _PLATEAU_MIN_S.
_PLATEAU_MAX_V_PER_S = 0.05
_PLATEAU_MIN_S = 0.5
_PLATEAU_SLOPE_BASE_S = 0.1
# Plateaus closer than this are one mark the hand paused on twice.
_PLATEAU_MERGE_V = 0.02
# A gyro window must see the rig turn at least this much to tell k from bias.
MIN_WINDOW_MOTION_DEG = 10.0


class CalibrationError(ValueError):
    """The recordings cannot give the calibration asked for; the message says why."""


def smooth(values: np.ndarray, samples: int = REFERENCE_SMOOTHING_SAMPLES) -> np.ndarray:
    """Centred moving average over ``samples`` (the ends repeat the edge value)."""
    from scipy.ndimage import uniform_filter1d
    return uniform_filter1d(np.asarray(values, dtype=float), size=samples, axis=0, mode="nearest")


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


# --- the rig's reference: the potentiometer --------------------------------------------------


@dataclass(frozen=True)
class PotentiometerFit:
    """``angle_deg = deg_per_v * volts + offset_deg``: the rig's instrument calibration."""

    deg_per_v: float
    offset_deg: float
    # fitted from marks: RMS error at the marks, and the plateau voltages found
    rms_error_deg: float | None = None
    plateaus_v: tuple[float, ...] = ()

    def angle_deg(self, volts: np.ndarray) -> np.ndarray:
        return self.deg_per_v * np.asarray(volts, dtype=float) + self.offset_deg


# The report's rig (docs/conventions.md §4): angle = 69.5 V − 54.3.
REPORT_POTENTIOMETER = PotentiometerFit(69.5, -54.3)


def find_plateaus(volts: np.ndarray, rate_hz: float) -> list[slice]:
    """Where the rig was held still: runs of at least 0.5 s with the smoothed signal flat."""
    smoothed = smooth(volts)
    half = max(1, int(round(_PLATEAU_SLOPE_BASE_S * rate_hz / 2)))
    slope = np.zeros(len(smoothed))
    slope[half:-half] = (smoothed[2 * half:] - smoothed[:-2 * half]) * rate_hz / (2 * half)
    slope[:half], slope[-half:] = slope[half], slope[-half - 1]
    still = np.abs(slope) < _PLATEAU_MAX_V_PER_S
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(np.int8), [0]))))
    runs = [slice(a, b) for a, b in zip(edges[::2], edges[1::2], strict=False) if b - a >= _PLATEAU_MIN_S * rate_hz]
    merged: list[slice] = []
    for run in runs:
        if merged and abs(np.mean(volts[run]) - np.mean(volts[merged[-1]])) < _PLATEAU_MERGE_V:
            merged[-1] = slice(merged[-1].start, run.stop)
        else:
            merged.append(run)
    return merged


def fit_potentiometer(volts: np.ndarray, rate_hz: float, marks_deg: list[float]) -> PotentiometerFit:
    """The report's instrument calibration: the rig held at marked angles, in order.

    Each still plateau of the potentiometer signal is matched to the next
    mark; ``angle = a V + b`` is the least-squares line through them (the
    minimum of the report's RMS surface, without its grid: docs/calibration.md §3).
    """
    from scipy import stats
    if len(marks_deg) < 2:
        raise CalibrationError("fitting the potentiometer needs two marks or more")
    volts = np.asarray(volts, dtype=float)
    plateaus = find_plateaus(volts, rate_hz)
    if len(plateaus) != len(marks_deg):
        raise CalibrationError(
            f"the reference channel holds still {len(plateaus)} times but {len(marks_deg)} marks were given: "
            "hold the rig at each mark for at least 0.5 s and list the marks in the order visited")
    levels = np.array([np.mean(volts[p]) for p in plateaus])
    line = stats.linregress(levels, np.asarray(marks_deg, dtype=float))
    residual = line.slope * levels + line.intercept - np.asarray(marks_deg, dtype=float)
    return PotentiometerFit(float(line.slope), float(line.intercept), rms(residual), tuple(levels.tolist()))


def rig_reference_deg(pot_volts: np.ndarray, pot: PotentiometerFit, reverse: bool = False) -> np.ndarray:
    """The rig angle from the potentiometer, smoothed as the report does; ``reverse`` flips its sense."""
    angle = smooth(pot.angle_deg(pot_volts))
    return -angle if reverse else angle


# --- accelerometer on the rig ----------------------------------------------------------------


@dataclass(frozen=True)
class TiltAxis:
    """How one accelerometer axis sees the rig angle: ``component = sign * (sin|cos) θ``."""

    sign: float
    uses_cos: bool

    def component_g(self, angle_deg: np.ndarray) -> np.ndarray:
        """Gravity along the axis (g) at rig angle θ."""
        theta = np.radians(angle_deg)
        return self.sign * (np.cos(theta) if self.uses_cos else np.sin(theta))

    def angle_deg(self, accel_g: np.ndarray) -> np.ndarray:
        """The sensor-derived angle (docs/conventions.md §3), in the range asin/acos give."""
        x = np.clip(self.sign * np.asarray(accel_g, dtype=float), -1.0, 1.0)
        return np.degrees(np.arccos(x) if self.uses_cos else np.arcsin(x))

    def well_conditioned(self, angle_deg: np.ndarray) -> np.ndarray:
        """Samples where the angle function is less steep than at 75° from the fold."""
        theta = np.radians(angle_deg)
        slope = np.abs(np.sin(theta) if self.uses_cos else np.cos(theta))
        return slope >= math.cos(math.radians(_MAX_ANGLE_SLOPE_DEG))


TILT_AXES = {"ax": TiltAxis(1.0, False), "ay": TiltAxis(-1.0, False), "az": TiltAxis(-1.0, True)}


@dataclass(frozen=True)
class AccelRigFit:
    """One accelerometer axis: ``g = k * (volts - bias_v)`` and its RMS errors as angle and as g."""

    bias_v: float
    k: float
    rms_error_deg: float
    rms_error_g: float


def _sense_error(axis: str) -> CalibrationError:
    return CalibrationError(
        f"{axis} falls as the reference angle rises: the rig turned the other way round "
        "(pass --reverse) or the reference channel is not the potentiometer")


class RigAccelProblem:
    """The report's accelerometer cost: RMS of sensor-derived angle minus rig angle, over (bias, k).

    Both signals are smoothed alike (the report smooths the reference; the
    same on the sensor keeps them aligned and keeps noise from being
    rectified by asin/acos), and the samples where the angle function folds
    are left out.
    """

    def __init__(self, volts: np.ndarray, reference_deg: np.ndarray, axis: str) -> None:
        self.axis = axis
        self.tilt = TILT_AXES[axis]
        self.volts = np.asarray(volts, dtype=float)
        self.component_g = self.tilt.component_g(reference_deg)
        mask = self.tilt.well_conditioned(reference_deg)
        if mask.sum() < REFERENCE_SMOOTHING_SAMPLES or np.ptp(self.component_g) < 0.3:
            raise CalibrationError(
                f"{axis}: the rig did not turn the axis through enough of gravity (need about 20° or more "
                "away from level and from vertical)")
        self._smoothed = smooth(self.volts)[mask]
        self._target_deg = self.tilt.angle_deg(self.component_g[mask])

    def residuals_deg(self, bias_v: float, k: float) -> np.ndarray:
        return self.tilt.angle_deg(k * (self._smoothed - bias_v)) - self._target_deg

    def rms_deg(self, bias_v: float, k: float) -> float:
        return rms(self.residuals_deg(bias_v, k))

    def fit(self) -> AccelRigFit:
        """Start from the straight line volts vs gravity component, then minimise the angle RMS."""
        from scipy import optimize, stats
        line = stats.linregress(self.component_g, self.volts)
        if line.slope <= 0:
            raise _sense_error(self.axis)
        start = np.array([line.intercept, 1.0 / line.slope])
        result = optimize.least_squares(lambda p: self.residuals_deg(p[0], p[1]), start,
                                        x_scale=np.abs(start) * 0.01)
        bias_v, k = (float(v) for v in result.x)
        return AccelRigFit(bias_v, k, self.rms_deg(bias_v, k), rms(k * (self.volts - bias_v) - self.component_g))


# --- gyro on the rig -------------------------------------------------------------------------


@dataclass(frozen=True)
class GyroWindowFit:
    """One window: ``°/s = k * (volts - bias_v)`` and the RMS error of the integrated angle."""

    bias_v: float
    k: float
    rms_error_deg: float


@dataclass(frozen=True)
class GyroRigFit:
    """The gyro over N short windows: means as the board stores them, spreads as docs/calibration.md §3 shows."""

    bias_v: float
    k: float
    bias_sd_v: float
    k_sd: float
    rms_error_deg: float
    windows: tuple[GyroWindowFit, ...]


class RigGyroProblem:
    """The report's gyro cost: integrated rate against the rig angle, over short windows.

    Gyro bias drifts, so each window gets its own (bias, k); the board takes
    their means. In a window the integrated angle is
    ``a0 + k ∫V dt − k·bias·(t − t0)``, linear in ``(a0, k, k·bias)``: linear
    least squares finds the exact minimum of the RMS error, and ``a0`` (where
    the integration starts) is fitted rather than taken from one noisy sample.
    """

    def __init__(self, volts: np.ndarray, t_s: np.ndarray, reference_deg: np.ndarray, axis: str,
                 windows: int = 10, window_s: float = 3.0) -> None:
        self.axis = axis
        volts, t_s, reference_deg = (np.asarray(a, dtype=float) for a in (volts, t_s, reference_deg))
        if t_s[-1] - t_s[0] < window_s:
            raise CalibrationError(f"{axis}: the recording is shorter than one {window_s:g} s window")
        starts = np.linspace(t_s[0], t_s[-1] - window_s, windows)
        self.windows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for start in starts:
            part = (t_s >= start) & (t_s <= start + window_s)
            if np.ptp(reference_deg[part]) >= MIN_WINDOW_MOTION_DEG:
                self.windows.append((volts[part], t_s[part] - t_s[part][0], reference_deg[part]))
        if len(self.windows) < 2:
            raise CalibrationError(
                f"{axis}: only {len(self.windows)} of {windows} windows of {window_s:g} s see the rig turn "
                f"{MIN_WINDOW_MOTION_DEG:g}° or more: keep it moving, or use fewer or longer windows")

    def _integrated_deg(self, window: int, bias_v: float, k: float) -> tuple[np.ndarray, np.ndarray]:
        """The gyro angle with the best start angle for (bias, k), and the reference."""
        from scipy import integrate
        volts, t_s, reference = self.windows[window]
        angle = k * integrate.cumulative_trapezoid(volts - bias_v, t_s, initial=0.0)
        return angle + np.mean(reference - angle), reference

    def rms_deg(self, bias_v: float, k: float, window: int = 0) -> float:
        angle, reference = self._integrated_deg(window, bias_v, k)
        return rms(angle - reference)

    def _fit_window(self, window: int) -> GyroWindowFit:
        from scipy import integrate, linalg
        volts, t_s, reference = self.windows[window]
        design = np.column_stack([np.ones_like(t_s), integrate.cumulative_trapezoid(volts, t_s, initial=0.0), -t_s])
        (_, k, k_bias), *_ = linalg.lstsq(design, reference)
        return GyroWindowFit(float(k_bias / k), float(k), self.rms_deg(k_bias / k, k, window))

    def fit(self) -> GyroRigFit:
        fits = tuple(self._fit_window(w) for w in range(len(self.windows)))
        bias = np.array([f.bias_v for f in fits])
        k = np.array([f.k for f in fits])
        if np.mean(k) <= 0:
            raise _sense_error(self.axis)
        return GyroRigFit(float(np.mean(bias)), float(np.mean(k)), float(np.std(bias, ddof=1)),
                          float(np.std(k, ddof=1)), float(np.mean([f.rms_error_deg for f in fits])), fits)


def error_surface(cost: Callable[[float, float], float], bias_v: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``cost(bias, k)`` over a grid (len(bias) × len(k)), for Figures 6.43 and 6.46."""
    return np.array([[cost(b, kk) for kk in k] for b in bias_v])


# --- sensitivity variation (docs/calibration.md §2) -------------------------------------------


@dataclass(frozen=True)
class SensitivityFit:
    """Per accelerometer axis: the intercept (bias), the slope (gravity along the axis), the line's RMS."""

    bias_v: np.ndarray         # 3, V
    gravity_g: np.ndarray      # 3, g: the slope of volts against V/g
    rms_error_v: np.ndarray    # 3, V
    ranges: tuple[str, ...]


def fit_sensitivity_bias(mean_volts: dict[str, np.ndarray]) -> SensitivityFit:
    """Bias by sensitivity variation: the still board's output against each range's V/g.

    ``volts = bias + sensitivity * g_along_axis``: at zero sensitivity the
    output would be the bias whatever the pose, so the intercept of the line
    through the ranges is the bias, free of the alignment error of a single
    "level" reading (docs/calibration.md §2). The k of each range is the datasheet's.
    """
    from scipy import stats
    ranges = tuple(r for r in ACCEL_RANGES if r in mean_volts)
    if len(ranges) < 2:
        raise CalibrationError("sensitivity variation needs still recordings at two ranges or more")
    sensitivity = np.array([ACCEL_SENSITIVITY_V_PER_G[r] for r in ranges])
    volts = np.array([mean_volts[r] for r in ranges])  # ranges × 3
    lines = [stats.linregress(sensitivity, volts[:, axis]) for axis in range(3)]
    bias = np.array([line.intercept for line in lines])
    gravity = np.array([line.slope for line in lines])
    residual = volts - (bias + sensitivity[:, None] * gravity)
    return SensitivityFit(bias, gravity, np.sqrt(np.mean(residual ** 2, axis=0)), ranges)


# --- six-position tumble ---------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """Which accelerometer axis reads +1 g (points up) or −1 g (points down) in a still recording."""

    axis: int
    sign: int

    def __str__(self) -> str:
        return f"{AXES[self.axis]} {'up' if self.sign > 0 else 'down'}"


def classify_poses(mean_volts: np.ndarray) -> list[Pose]:
    """The pose of each still recording (P×3 mean accelerometer volts), from the data alone.

    Over a tumble each axis is level in most poses, so the median of its
    outputs is near its bias and half its spread near its sensitivity; the
    axis furthest from its median, in those units, is the one along gravity.
    """
    mean_volts = np.asarray(mean_volts, dtype=float)
    centre = np.median(mean_volts, axis=0)
    half_span = np.ptp(mean_volts, axis=0) / 2
    if np.any(half_span <= 0):
        raise CalibrationError("the recordings do not turn every axis: a six-position tumble needs "
                               "each axis up once and down once")
    deviation = (mean_volts - centre) / half_span
    axis = np.argmax(np.abs(deviation), axis=1)
    return [Pose(int(a), 1 if deviation[i, a] > 0 else -1) for i, a in enumerate(axis)]


@dataclass(frozen=True)
class SixPositionFit:
    bias_v: np.ndarray              # 3, V
    k: np.ndarray                   # 3, g/V
    rms_error_g: np.ndarray         # 3: per axis, RMS of |a| − 1 g over the poses with that axis vertical
    cross_axis_g_per_v: np.ndarray | None  # 3×3 off-diagonal terms of a full fit, when tilted poses determine them
    poses: tuple[Pose, ...]
    gyro_bias_v: np.ndarray         # 3, V: mean over all still samples
    gyro_bias_sd_v: np.ndarray      # 3, V: spread of the per-pose means (drift while tumbling)


# Cross-axis terms are fitted when the poses determine them this well (smallest over largest
# scaled singular value of the fit's Jacobian): tilted poses as well as the six.
_MIN_SINGULAR_RATIO = 1e-3
_OFF_DIAGONAL = ((0, 1), (0, 2), (1, 2))


def _scale_matrix(params: np.ndarray) -> np.ndarray:
    m = np.diag(params[3:6])
    for value, (i, j) in zip(params[6:], _OFF_DIAGONAL, strict=False):
        m[i, j] = m[j, i] = value
    return m


def _sphere_fit(accel_volts: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, bool]:
    """(bias, k[, cross]) with |M (V − bias)| = 1 g at every pose mean, and whether the poses pin them all.

    Axis-aligned poses alone leave cross-axis terms free (they change |a| only
    to second order); the Jacobian's rank at the solution tells.
    """
    from scipy import optimize
    def residuals(params: np.ndarray) -> np.ndarray:
        return np.linalg.norm((accel_volts - params[:3]) @ _scale_matrix(params).T, axis=1) - 1.0
    # a meaningful step of each parameter: 10 mV of bias, 1 % of scale
    step = np.concatenate([np.full(3, 0.01), 0.01 * start[3:6], np.full(len(start) - 6, 0.01 * np.mean(start[3:6]))])
    result = optimize.least_squares(residuals, start, x_scale=step)
    singular = np.linalg.svd(result.jac * step, compute_uv=False)
    return result.x, len(accel_volts) >= len(start) and singular[-1] > _MIN_SINGULAR_RATIO * singular[0]


def fit_six_position(still_volts: list[np.ndarray]) -> SixPositionFit:
    """Bias and scale per accelerometer axis from still recordings, one per pose, in any order.

    ``still_volts`` holds one N×6 array of volts per recording. Each axis
    must be up in one recording and down in another; the poses need not be
    exactly vertical, since only |a| = 1 g is asked of them (the ArduPilot and
    PX4 accelerometer calibration). The gyro bias is the mean of the same
    still data.
    """
    if len(still_volts) < 6:
        raise CalibrationError(f"a six-position calibration needs six still recordings or more, got {len(still_volts)}")
    means = np.array([np.mean(v, axis=0) for v in still_volts])
    poses = classify_poses(means[:, :3])
    missing = [str(Pose(a, s)) for a in range(3) for s in (1, -1) if Pose(a, s) not in poses]
    if missing:
        found = ", ".join(str(p) for p in poses)
        raise CalibrationError(f"no recording with {', '.join(missing)} (the recordings are: {found})")
    accel = means[:, :3]
    def along(axis: int, sign: int) -> float:
        return float(np.mean([accel[i, axis] for i, p in enumerate(poses) if p == Pose(axis, sign)]))

    up, down = (np.array([along(a, sign) for a in range(3)]) for sign in (1, -1))
    diagonal, _ = _sphere_fit(accel, np.concatenate([(up + down) / 2, 2.0 / (up - down)]))
    bias, k = diagonal[:3], diagonal[3:6]
    full, determined = _sphere_fit(accel, np.concatenate([diagonal, np.zeros(3)]))
    cross = _scale_matrix(full) - np.diag(full[3:6]) if determined else None
    samples_g = [(v[:, :3] - bias) * k for v in still_volts]
    magnitude_error = [np.linalg.norm(g, axis=1) - 1.0 for g in samples_g]
    rms_g = np.array([rms(np.concatenate([magnitude_error[i] for i, p in enumerate(poses) if p.axis == a]))
                      for a in range(3)])
    gyro_means = means[:, 3:]
    gyro_bias = np.concatenate([v[:, 3:] for v in still_volts]).mean(axis=0)
    return SixPositionFit(bias, k, rms_g, cross, tuple(poses), gyro_bias, np.std(gyro_means, axis=0, ddof=1))
