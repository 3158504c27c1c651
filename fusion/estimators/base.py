"""The estimator interface every attitude filter implements, and how its settings are described.

Every estimator has a frozen dataclass of settings whose field names carry
their units and whose metadata gives unit, range and meaning, so the same
description serves config files, MAVLink parameters and ``--help``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, Sequence

from fusion import validation as check
from fusion.frames import Attitude


class Estimator(Protocol):
    """One calibrated sample in, attitude out.

    ``sample`` is ``(ax, ay, az, wx, wy, wz)``: specific force in g and body
    rates in °/s, body FRD; ``dt_s`` is the time since the previous sample on
    the IMU's clock (larger where frames were lost); ``railed`` is the
    :mod:`fusion.saturation` mask of channels at a sensor or ADC limit in
    this sample (bits 0–2 accelerometer x, y, z; 3–5 gyro x, y, z).
    """

    name: str
    settings: Any

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude: ...

    def configure(self, settings: Any) -> None:
        """Apply new settings from the next sample on, keeping the attitude and bias estimates."""


def setting(default: float, unit: str, low: float, high: float, param: str, doc: str) -> Any:
    """A settings field: its default, unit, allowed range [low, high], its parameter name (``EST_…``, at most
    16 characters: what a ground station and the config call it) and what it does."""
    return dataclasses.field(default=default, metadata={"unit": unit, "min": low, "max": high, "param": param,
                                                        "doc": doc})


class Settings:
    """Base of the settings dataclasses: a value outside its documented range is refused."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            meta = f.metadata
            check.number(getattr(self, f.name), f"{type(self).__name__}.{f.name} ({meta['unit']})",
                         meta["min"], meta["max"])


@dataclasses.dataclass(frozen=True)
class NoSettings(Settings):
    """For the single-sensor references, which have nothing to tune."""
