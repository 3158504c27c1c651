"""EST_* parameters: the running estimator's settings, retuned live from a ground station.

The table is the estimator's own settings dataclass (``fusion/estimators/base.py``): each field's
metadata gives its unit, range and meaning, and its parameter name where it declares one
(docs/estimator.md lists the default estimator's).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from fusion.estimators.base import Estimator
from gateway.mavlink.parameters import INT32, REAL32, Param

# How a settings field that declares no name becomes a 16-character one: units go (the unit is the
# parameter's metadata), long words shorten.
_UNIT_TOKENS = {"hz", "s", "s2", "deg", "deg2", "dps", "dps2", "g", "per", "v", "rad"}
_SHORT_WORDS = {"accel": "ACC", "lowpass": "LPF", "tolerance": "TOL", "vibration": "VIB", "window": "WIN",
                "initial": "INIT", "average": "AVG", "startup": "START", "error": "ERR", "limit": "LIM",
                "still": "STL", "angle": "ANG", "manoeuvre": "MAN", "constant": "CONST", "threshold": "THR",
                "magnitude": "MAG"}


def estimator_param_name(field: dataclasses.Field[Any]) -> str:
    """The field's declared ``param`` name; else from its name: ``still_max_rate_dps`` → ``EST_STL_MAX_RATE``."""
    declared = field.metadata.get("param")
    if declared:
        return declared
    words = field.name.split("_")
    while len(words) > 1 and words[-1] in _UNIT_TOKENS:
        words.pop()
    return "EST_" + "_".join(_SHORT_WORDS.get(w, w.upper()) for w in words)


def estimator_params(estimator: Estimator) -> list[Param]:
    """EST_* from the estimator's settings dataclass (field names carry units; metadata bounds them)."""
    out = []
    for f in dataclasses.fields(estimator.settings):
        meta = f.metadata
        kind = INT32 if f.type in ("int", int, "bool", bool) else REAL32

        def get(field: str = f.name) -> float:
            return float(getattr(estimator.settings, field))

        def apply(value: float, field: str = f.name, kind: int = kind) -> None:
            estimator.configure(dataclasses.replace(estimator.settings, **{field: int(value) if kind == INT32
                                                                          else value}))

        out.append(Param(estimator_param_name(f), kind, meta.get("unit", ""), meta.get("doc", f.name), get, apply,
                         meta.get("min", float("-inf")), meta.get("max", float("inf"))))
    return out
