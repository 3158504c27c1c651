"""Figures like the report's 6.62–6.66: estimates against the reference over time, and their errors.

matplotlib is an optional extra (``pip install .[plot]``), imported only here.
"""

from __future__ import annotations

import os
import re
from typing import Mapping

import numpy as np

from fusion.evaluation import AXES, Run, Trial, errors

# the two single-sensor references are drawn thin and grey-ish behind the estimators
_REFERENCE_STYLE = {"accel-only": {"color": "0.7", "lw": 0.5}, "gyro-only": {"color": "tab:brown", "lw": 0.8}}


def plot_trial(trial: Trial, runs: Mapping[str, Run], directory: str) -> list[str]:
    """One PNG per referenced axis: angles over time (top) and each estimator's error (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(directory, exist_ok=True)
    slug = re.sub(r"[^a-z0-9]+", "-", trial.name.lower()).strip("-")
    t = trial.t_s - trial.t_s[0]
    paths = []
    for axis, axis_name in enumerate(AXES):
        reference = trial.reference_deg[:, axis]
        if np.isnan(reference).all():
            continue
        fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(11, 7))
        for name, result in runs.items():
            style = _REFERENCE_STYLE.get(name, {"lw": 1.0})
            top.plot(t, result.attitude[:, axis], label=name, **style)
            if name not in _REFERENCE_STYLE:
                bottom.plot(t, errors(result, trial)[0][:, axis], label=name, lw=0.8)
        top.plot(t, reference, "k--", lw=1.2, label="reference")
        top.set_ylabel(f"{axis_name} (°)")
        top.set_title(f"{trial.name}: {axis_name}")
        top.legend(loc="upper right", fontsize=8, ncol=3)
        bottom.axhline(0.0, color="k", lw=0.5)
        bottom.set_ylabel(f"{axis_name} error (°)")
        bottom.set_xlabel("time (s)")
        bottom.legend(loc="upper right", fontsize=8, ncol=3)
        fig.tight_layout()
        path = os.path.join(directory, f"{slug}-{axis_name}.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
