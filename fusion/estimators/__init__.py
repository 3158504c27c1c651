"""Attitude estimators, one module each, behind :class:`~fusion.estimators.base.Estimator`."""

from __future__ import annotations

from typing import Callable

from fusion.estimators.angular_kalman import AngularKalman
from fusion.estimators.base import Attitude, Estimator
from fusion.estimators.baselines import AccelOnly, GyroOnly

ESTIMATORS: dict[str, Callable[[], Estimator]] = {
    AngularKalman.name: AngularKalman,
    AccelOnly.name: AccelOnly,
    GyroOnly.name: GyroOnly,
}
DEFAULT_ESTIMATOR = AngularKalman.name


def make_estimator(name: str) -> Estimator:
    """A fresh estimator by its name (``--estimator``); ValueError names the choices."""
    try:
        return ESTIMATORS[name]()
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}: choose one of {', '.join(ESTIMATORS)}") from None


__all__ = ["Attitude", "Estimator", "ESTIMATORS", "DEFAULT_ESTIMATOR", "make_estimator"]
