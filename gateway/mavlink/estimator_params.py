"""EST_* parameters: the running estimator's settings, retuned live from a ground station.

The table is the estimator's own settings dataclass (``fusion/estimators/base.py``): each field's
metadata gives its unit, range, meaning and parameter name
(docs/estimator.md lists the default estimator's).
"""

from __future__ import annotations

import dataclasses

from fusion.estimators.base import Estimator
from gateway.mavlink.parameters import INT32, REAL32, Param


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

        out.append(Param(meta["param"], kind, meta.get("unit", ""), meta.get("doc", f.name), get, apply,
                         meta.get("min", float("-inf")), meta.get("max", float("inf"))))
    return out
