"""Figures of estimates against the reference over time, and their errors (as the report drew its filters').

One PNG per trial: roll, pitch and yaw (roll and yaw unwrapped, as their reference) with the
reference and at most :data:`MAX_ESTIMATES` estimators, the accelerometer-only
tilt in its own panel (it is far noisier and would set everyone's y-range),
and the inclination error. Each y-range fits what is drawn (robust
percentiles, so one spike does not flatten the rest); legends sit right of
the axes, off the data.

matplotlib is an optional extra (``pip install .[plot]``), imported only here.
"""

from __future__ import annotations

import os
import re
from typing import Mapping, Sequence

import numpy as np

from fusion.evaluation import AXES, Run, errors, score
from fusion.recordings import ReferenceTrial

MAX_ESTIMATES = 4          # with the reference: five series a panel
_ACCEL_ONLY = "accel-only"
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


def fitted_range(series: Sequence[np.ndarray], low_pct: float = 0.5, high_pct: float = 99.5,
                 min_span: float = 1.0) -> tuple[float, float]:
    """A y-range holding the bulk of every series, with 8 % margin and at least ``min_span`` tall.

    The minimum span keeps a flat line flat: autoscaling a nearly constant
    trace stretches its noise into peaks.
    """
    values = np.concatenate([np.asarray(s, dtype=float).ravel() for s in series])
    values = values[np.isfinite(values)]
    if not len(values):
        return -min_span / 2, min_span / 2
    low, high = np.percentile(values, [low_pct, high_pct])
    if high - low < min_span:
        mid = 0.5 * (high + low)
        low, high = mid - min_span / 2, mid + min_span / 2
    margin = 0.08 * (high - low)
    return float(low - margin), float(high + margin)


def unwrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    """Unwrap an angle in degrees, carrying over NaN gaps (the cameras lost the body there)."""
    out = np.full(len(angle_deg), np.nan)
    known = np.isfinite(angle_deg)
    if known.any():
        out[known] = np.degrees(np.unwrap(np.radians(angle_deg[known])))
    return out


def _shown(trial: ReferenceTrial, runs: Mapping[str, Run]) -> list[str]:
    """The first estimator given (the default, as evaluate orders them), then the best scoring others."""
    names = [n for n in runs if n != _ACCEL_ONLY]
    if not names:
        return []
    first, rest = names[0], names[1:]
    rest.sort(key=lambda n: score(runs[n], trial).inclination_rms_deg)
    return [first, *rest][:MAX_ESTIMATES]


def plot_trial(trial: ReferenceTrial, runs: Mapping[str, Run], directory: str) -> list[str]:
    """Write the trial's figure into ``directory``; returns its path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(directory, exist_ok=True)
    slug = re.sub(r"[^a-z0-9]+", "-", trial.name.lower()).strip("-")
    t = trial.t_s - trial.t_s[0]
    shown = _shown(trial, runs)
    # roll and yaw unwrapped (a roll past ±180° would draw as vertical lines), estimates like their reference
    reference = np.column_stack([unwrap_deg(trial.reference_tilt_deg[:, 0]), trial.reference_tilt_deg[:, 1],
                                 unwrap_deg(trial.yaw_deg)])
    panels = 3 + (_ACCEL_ONLY in runs) + 1
    fig, axes = plt.subplots(panels, 1, sharex=True, figsize=(12, 2.3 * panels))
    for axis, ax in enumerate(axes[:3]):
        drawn = [reference[:, axis]]
        ax.plot(t, reference[:, axis], "k", lw=1.6, label="reference")
        for name, colour in zip(shown, _COLOURS, strict=False):
            values = runs[name].attitude[:, axis]
            if axis != 1:
                values = unwrap_deg(values)
            drawn.append(values)
            ax.plot(t, values, color=colour, lw=0.9, label=name)
        ax.set_ylim(*fitted_range(drawn))
        ax.set_ylabel(f"{AXES[axis]} (°)")
        ax.grid(True, alpha=0.3)
    axes[2].set_title("yaw: no absolute reference on a 6-axis IMU, every estimate starts at 0 and drifts",
                      fontsize=8, loc="left")
    if _ACCEL_ONLY in runs:
        ax = axes[3]
        accel = np.column_stack([unwrap_deg(runs[_ACCEL_ONLY].attitude[:, 0]), runs[_ACCEL_ONLY].attitude[:, 1]])
        ax.plot(t, reference[:, 0], "k", lw=1.4, label="reference roll")
        ax.plot(t, reference[:, 1], color="0.5", lw=1.4, label="reference pitch")
        ax.plot(t, accel[:, 0], color="tab:purple", lw=0.5, label="accel-only roll")
        ax.plot(t, accel[:, 1], color="tab:pink", lw=0.5, label="accel-only pitch")
        ax.set_ylim(*fitted_range([reference[:, :2], accel[:, :2]]))
        ax.set_ylabel("accel-only (°)")
        ax.grid(True, alpha=0.3)
    ax = axes[-1]
    drawn = []
    for name, colour in zip(shown, _COLOURS, strict=False):
        err = errors(runs[name], trial)[:, 0]
        err[~trial.scored] = np.nan
        drawn.append(err)
        ax.plot(t, err, color=colour, lw=0.8, label=f"{name} ({score(runs[name], trial).inclination_rms_deg:.2f}° RMS)")
    low, high = fitted_range(drawn, 0.0, 99.5)
    ax.set_ylim(0.0, high)
    ax.set_ylabel("inclination error (°)")
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    for ax in axes:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    title = trial.name + (f"\n{trial.source}" if trial.source else "")
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    path = os.path.join(directory, f"{slug}.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]
