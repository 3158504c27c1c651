"""MAVLink parameters: the table a ground station sees over the running gateway.

Each parameter reads and writes the live pipeline, so a PARAM_SET from a ground station changes the
next frame. The table is made of the CAL_/MNT_ (``calibration_params``), EST_ (``estimator_params``)
and SR_ (``schedule``) parameters, each family named where what it sets is declared. What a ground
station set persists to an overrides file (``param_file``) applied again at the next start; how a
value travels on the wire is ``param_wire``'s.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink.param_file import Overrides, OverridesFile, Saver

log = logging.getLogger("imu-gateway")

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
MAX_NAME = 16


class Refusal(str):
    """Why a value was refused (the text a user reads) with the PARAM_ERROR code that says it on the wire."""

    code: int

    def __new__(cls, text: str, code: int = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE) -> "Refusal":
        refusal = super().__new__(cls, text)
        refusal.code = code
        return refusal


@dataclass
class Param:
    """One parameter: how to read it, how to apply it, and what it means."""

    name: str
    kind: int                      # INT32: a whole number (sent as REAL32 all the same, see param_wire.to_wire)
    unit: str
    doc: str
    get: Callable[[], float]
    apply: Callable[[float], None] | None   # None: read-only
    minimum: float = float("-inf")
    maximum: float = float("inf")
    # where an override persists: "settings" for all boards, "board" per board file (gyro,
    # mounting), "range" per board file and accelerometer range
    group: str = "settings"
    # what a ground station shows for a whole-number parameter: its named values, its named bits
    values: tuple[tuple[int, str], ...] = ()
    bits: tuple[tuple[int, str], ...] = ()

    def __post_init__(self) -> None:
        if len(self.name) > MAX_NAME:
            raise ValueError(f"parameter name {self.name!r} is longer than {MAX_NAME} characters")


class ParamStore:
    """The ordered parameter table a ground station sees, and what of it was overridden."""

    def __init__(self, params: list[Param], path: str | None, board_key: str, range_key: str) -> None:
        """``board_key``/``range_key`` name the board file (and range) calibration overrides belong to."""
        self.params = params
        self.index = {p.name: i for i, p in enumerate(params)}
        if len(self.index) != len(params):
            raise ValueError("duplicate parameter names")
        self.path = path
        # each value before any override: the board file's, the config's, the estimator's (metadata)
        self.defaults = {p.name: p.get() for p in params}
        self.calibration_keys = {"board": board_key, "range": range_key}
        # only what a ground station set (or the file held) is written back, so a later edit of
        # the board file is not silently undone by a stale copy of every value
        self.overridden: set[str] = set()
        self.file = OverridesFile(path) if path else None
        self._saver = Saver(self.overrides, self.file) if self.file else None

    def __len__(self) -> int:
        return len(self.params)

    def find(self, name: str | None = None, index: int = -1) -> tuple[int, Param] | None:
        if name:
            i = self.index.get(name)
            return None if i is None else (i, self.params[i])
        if 0 <= index < len(self.params):
            return index, self.params[index]
        return None

    def set(self, name: str, value: float, persist: bool = True) -> Refusal | None:
        """Apply ``value``; None when done, else why it was refused (the value stays). A persisted change
        is saved soon after, off the caller's thread (``flush`` saves at once)."""
        found = self.find(name)
        if found is None:
            return Refusal(f"no parameter {name}", mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        param = found[1]
        if param.apply is None:
            return Refusal(f"{name} is read-only", mavlink.MAV_PARAM_ERROR_READ_ONLY)
        if value != value or not param.minimum <= value <= param.maximum:
            return Refusal(f"{name} {value:g} out of range [{param.minimum:g}, {param.maximum:g}] {param.unit}")
        if param.kind == INT32:
            if value != int(value):
                return Refusal(f"{name} takes a whole number")
            value = int(value)
        try:
            param.apply(value)
        except ValueError as exc:
            return Refusal(f"{name}: {exc}")
        self.overridden.add(name)
        if persist and self._saver is not None:
            self._saver.changed()
        return None

    def set_all(self, values: dict[str, float]) -> Refusal | None:
        """Apply several values as one change: all of them, or (refused, or failing) none."""
        before = {}
        overridden = set(self.overridden)
        for name, value in values.items():
            found = self.find(name)
            if found is not None:
                before[name] = found[1].get()
            refused = self.set(name, value, persist=False)
            if refused is not None:
                for done, old in before.items():
                    if done != name:
                        self.set(done, old, persist=False)
                self.overridden = overridden
                return refused
        if self._saver is not None:
            self._saver.changed()
        return None

    def flush(self) -> None:
        """Save what changed now and wait for it (at exit, in tests)."""
        if self._saver is not None:
            self._saver.flush()

    def close(self) -> None:
        """Save what is pending and stop the saving thread."""
        if self._saver is not None:
            self._saver.close()

    def overrides(self) -> Overrides:
        """The overridden values, by group; INT32 ones as whole numbers."""
        def values(group: str) -> dict[str, float | int]:
            return {p.name: int(p.get()) if p.kind == INT32 else p.get() for p in self.params
                    if p.group == group and p.name in self.overridden}
        return {"calibration": {key: values(group) for group, key in self.calibration_keys.items()},
                "settings": values("settings")}

    def load(self) -> int:
        """Apply the overrides file, if there is one; returns how many values applied."""
        if self.file is None:
            return 0
        self.file.remove_stale_temporaries()
        values = self.file.values(list(self.calibration_keys.values()))
        if values is None:
            return 0
        before = {p.name: p.get() for p in self.params}
        applied = 0
        for name, value in values.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                log.warning("parameters file %s: %s: %r is not a number, ignored", self.path, name, value)
                continue
            refused = self.set(str(name), float(value), persist=False)
            if refused:
                log.warning("parameters file %s: %s, ignored", self.path, refused)
            else:
                applied += 1
        log.info("parameters file %s: %d overrides applied", self.path, applied)
        shadowed = [f"{p.name} {p.get():g} (board file: {before[p.name]:g})" for p in self.params
                    if p.group != "settings" and p.name in self.overridden and p.get() != before[p.name]]
        if shadowed:
            log.warning("parameters file %s overrides the board file: %s", self.path, ", ".join(shadowed))
        return applied


