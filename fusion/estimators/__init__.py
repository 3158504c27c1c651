"""Attitude estimators, one module each, behind :class:`~fusion.estimators.base.Estimator`."""

from __future__ import annotations

from typing import Any

from fusion.estimators.angular_kalman import AngularKalman
from fusion.estimators.base import Attitude, Estimator
from fusion.estimators.baselines import AccelOnly, GyroOnly
from fusion.estimators.complementary import Complementary
from fusion.estimators.helicopter import Helicopter
from fusion.estimators.vqf import Vqf

ESTIMATORS: dict[str, type] = {
    cls.name: cls for cls in (Helicopter, Vqf, AngularKalman, Complementary, AccelOnly, GyroOnly)
}
DEFAULT_ESTIMATOR = Helicopter.name


def make_estimator(name: str, settings: Any = None) -> Estimator:
    """A fresh estimator by its name (``--estimator``), with its default settings unless given.

    ValueError names the choices.
    """
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}: choose one of {', '.join(ESTIMATORS)}") from None
    return cls(settings)


def summary(name: str) -> str:
    """What the estimator ``name`` is, in a line: its class's ``summary``, else its docstring's first line.

    Help texts take it from here, so they describe the estimators the code has.
    """
    cls = ESTIMATORS[name]
    text = getattr(cls, "summary", None) or (cls.__doc__ or name).strip().splitlines()[0]
    return text.rstrip(".")


__all__ = ["Attitude", "Estimator", "ESTIMATORS", "DEFAULT_ESTIMATOR", "make_estimator", "summary"]
