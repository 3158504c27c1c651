"""MAVLink parameters: the running gateway's calibration, mounting, estimator tuning and rates.

Each parameter reads and writes the live pipeline, so a PARAM_SET from a
ground station changes the next frame. Changes persist to an overrides
YAML file (write, fsync, rename: a crash never leaves half a file) that is
applied again at the next start. Saving is off the live loop: changes are
coalesced and written by a background thread once they have been quiet for
:data:`SAVE_QUIET_S` (at most :data:`SAVE_LATEST_S` after the first of a
burst), so a ground station that sets a thousand values a second costs one
write, not a thousand fsyncs on the per-frame path.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import yaml
from pymavlink.dialects.v20 import common as mavlink

from fusion import validation as check
from fusion.boards import AXES, Board, Calibration
from fusion.yamlfile import parse_yaml, read_text, write_atomically
from gateway.errors import UserError

log = logging.getLogger("imu-gateway")

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
MAX_NAME = 16

# a level trim corrects a board mounted a little off level, as ArduPilot's AHRS_TRIM (±10°); more is a
# mounting to fix with MNT_AXES/MNT_SIGNS
MAX_TRIM_DEG = 10.0

# mounting as two integers a ground station can set one at a time: each value
# of either is a valid mounting, so no intermediate state is ever refused
MOUNT_PERMUTATIONS = (123, 132, 213, 231, 312, 321)

RATE_PARAM_NAMES = {"HEARTBEAT": "SR_HEARTBEAT", "SYS_STATUS": "SR_SYS_STATUS", "SYSTEM_TIME": "SR_SYSTEM_TIME",
                    "ATTITUDE": "SR_ATTITUDE", "ATTITUDE_QUATERNION": "SR_ATT_QUAT", "RAW_IMU": "SR_RAW_IMU",
                    "SCALED_IMU": "SR_SCALED_IMU", "HIGHRES_IMU": "SR_HIGHRES_IMU", "VIBRATION": "SR_VIBRATION"}


SAVE_QUIET_S = 0.3      # a change is saved once no other came for this long …
SAVE_LATEST_S = 1.0     # … or this long after the first unsaved one, whichever is first
_STALE_TMP_S = 10.0     # a temporary file this old is left by a killed gateway, not being written


class ParamsFileError(UserError):
    """An overrides file that cannot be read or written."""


class Refusal(str):
    """Why a value was refused (the text a user reads) with the PARAM_ERROR code that says it on the wire."""

    code: int

    def __new__(cls, text: str, code: int = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE) -> "Refusal":
        refusal = super().__new__(cls, text)
        refusal.code = code
        return refusal


def to_wire(value: float) -> tuple[float, int]:
    """PARAM_VALUE's (param_value, param_type) for ``value``: every parameter REAL32 holding its number.

    An integer typed INT32 would have to be encoded byte-wise or C-cast, and clients disagree which:
    MAVProxy casts for every autopilot but PX4, MAVSDK casts only for ArduPilot, QGroundControl goes
    by AUTOPILOT_VERSION's capability bits. A REAL32 is read the same by all of them, and every value
    of this table is exact in a float (whole numbers here are far below 2**24). Which parameters are
    whole numbers is said by the parameter metadata (decimal places 0) and enforced on PARAM_SET.
    """
    return float(value), REAL32


_BYTEWISE = {mavlink.MAV_PARAM_TYPE_UINT8: "<Bxxx", mavlink.MAV_PARAM_TYPE_INT8: "<bxxx",
             mavlink.MAV_PARAM_TYPE_UINT16: "<Hxx", mavlink.MAV_PARAM_TYPE_INT16: "<hxx",
             mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}


def from_wire(param: Param, wire_type: int, wire_value: float) -> float | Refusal:
    """The value a PARAM_SET means, in whichever form a client sends it.

    REAL32 (or 0) is the number itself: MAVProxy's ``param set``, MAVSDK's set of a REAL32, ArduPilot's
    rule. An integer type is what a client that once read this parameter as INT32 sends (older
    gateways said INT32): byte-wise (MAVSDK, QGroundControl for a generic autopilot) or C-cast
    (pymavlink's plain ``param_set_send``). The byte-wise reading is taken unless only the C-cast one
    is a valid value: a byte-wise integer of this table's size is a denormal float, never a whole
    number like 4.0.
    """
    if wire_type in _BYTEWISE:
        if param.kind != INT32:
            return Refusal("a REAL32 parameter takes REAL32")
        value = float(struct.unpack(_BYTEWISE[wire_type], struct.pack("<f", wire_value))[0])
        if not param.minimum <= value <= param.maximum and float(wire_value).is_integer() \
                and param.minimum <= wire_value <= param.maximum:
            return float(wire_value)
        return value
    if wire_type in (REAL32, 0):
        return float(wire_value)
    return Refusal(f"parameter type {wire_type} is not supported")


@dataclass
class Param:
    """One parameter: how to read it, how to apply it, and what it means."""

    name: str
    kind: int                      # INT32: a whole number (sent as REAL32 all the same, see to_wire)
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
    """The ordered parameter table a ground station sees, and its overrides file."""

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
        self._saver = _Saver(self) if path else None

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

    def overrides(self) -> dict[str, dict[str, Any]]:
        """The overridden values, by group; INT32 ones as whole numbers."""
        def values(group: str) -> dict[str, float | int]:
            return {p.name: int(p.get()) if p.kind == INT32 else p.get() for p in self.params
                    if p.group == group and p.name in self.overridden}
        return {"calibration": {key: values(group) for group, key in self.calibration_keys.items()},
                "settings": values("settings")}

    def save(self, mine: dict[str, dict[str, Any]] | None = None) -> None:
        """Atomically replace the overrides file with ``mine`` (the overrides now when None), keeping
        other boards' calibrations in it."""
        assert self.path
        path = Path(self.path)
        try:
            data = _read_overrides(path) if path.exists() else {}
        except ParamsFileError as exc:
            # someone broke the file while we ran: keep the value in memory, leave their file alone
            log.error("%s; the change applies until restart", exc)
            return
        mine = self.overrides() if mine is None else mine
        data.setdefault("calibration", {}).update(mine["calibration"])
        data["settings"] = mine["settings"]
        text = "# imu-gateway parameter overrides: written by the gateway on PARAM_SET.\n" + \
            yaml.safe_dump(data, sort_keys=True)
        try:
            write_atomically(path, text)
        except OSError as exc:
            log.error("parameters file %s: cannot write (%s); the change applies until restart", path,
                      exc.strerror)

    def remove_stale_temporaries(self) -> int:
        """Delete ``.NAME.*.tmp`` files a killed gateway left beside the overrides file; returns how many."""
        if not self.path:
            return 0
        path = Path(self.path)
        removed = 0
        for tmp in path.parent.glob(f".{path.name}.*.tmp"):
            try:
                if time.time() - tmp.stat().st_mtime > _STALE_TMP_S:
                    tmp.unlink()
                    removed += 1
            except OSError:
                continue
        if removed:
            log.info("parameters file %s: removed %d temporary files an earlier run left", path, removed)
        return removed

    def load(self) -> int:
        """Apply the overrides file, if there is one; returns how many values applied."""
        self.remove_stale_temporaries()
        if not self.path or not Path(self.path).exists():
            return 0
        data = _read_overrides(Path(self.path))
        values = dict(data.get("settings") or {})
        for key in self.calibration_keys.values():
            values.update((data.get("calibration") or {}).get(key) or {})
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


class _Saver:
    """Writes the overrides file on a thread of its own, coalescing changes (see the module's docstring).

    The loop thread only snapshots the overrides (a few dict operations) when a save is due; the thread
    does the YAML, the write and the fsyncs.
    """

    def __init__(self, store: ParamStore) -> None:
        self.store = store
        self._lock = threading.Condition()
        self._first_s: float | None = None    # monotonic time of the first unsaved change
        self._last_s = 0.0
        self._writing = False
        self._closed = False
        self._thread: threading.Thread | None = None

    def changed(self) -> None:
        with self._lock:
            now = time.monotonic()
            if self._first_s is None:
                self._first_s = now
            self._last_s = now
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="params-saver", daemon=True)
                self._thread.start()
            self._lock.notify()

    def _due_in(self) -> float | None:
        """Seconds until the pending changes are due (0: now), None with nothing pending."""
        if self._first_s is None:
            return None
        now = time.monotonic()
        return max(0.0, min(self._last_s + SAVE_QUIET_S, self._first_s + SAVE_LATEST_S) - now)

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._closed:
                    due_in = self._due_in()
                    if due_in == 0.0:
                        break
                    self._lock.wait(due_in)
                if self._first_s is None:
                    return    # closed with nothing to save
                self._first_s = None
                self._writing = True
            try:
                # a change made from here on sets _first_s again and is saved next time
                self.store.save(self.store.overrides())
            except Exception:  # the gateway must go on: the values stay in memory, the next change retries
                log.exception("parameters file %s: saving failed", self.store.path)
            with self._lock:
                self._writing = False
                self._lock.notify_all()
                if self._closed and self._first_s is None:
                    return

    def flush(self) -> None:
        with self._lock:
            if self._thread is None:
                return
            if self._first_s is not None:
                self._first_s = self._last_s = -1e9     # due now
                self._lock.notify_all()
            while self._first_s is not None or self._writing:
                self._lock.wait(0.05)

    def close(self) -> None:
        self.flush()
        with self._lock:
            self._closed = True
            self._lock.notify_all()
        if self._thread is not None:
            self._thread.join(5.0)


def _read_overrides(path: Path) -> dict[str, Any]:
    where = f"parameters file {path}"
    data = parse_yaml(read_text(path, where, ParamsFileError), where, ParamsFileError)
    if data is None:
        return {}
    if not isinstance(data, dict) or not all(isinstance(data.get(k, {}) or {}, dict)
                                             for k in ("settings", "calibration")):
        raise ParamsFileError(f"{where}: expected 'settings' and 'calibration' mappings")
    check.known_keys(data, ("settings", "calibration"), where, error=ParamsFileError)
    if not all(isinstance(board or {}, dict) for board in (data.get("calibration") or {}).values()):
        raise ParamsFileError(f"{where}: calibration: expected a mapping of parameters per board")
    return data


def default_params_path(config_path: str | None) -> str:
    """Next to the config file; without one, in the user's config folder."""
    if config_path:
        p = Path(config_path)
        return str(p.with_name(p.stem + ".params.yaml"))
    base = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return str(base / "imu-gateway" / "params.yaml")


class CalibrationParams:
    """CAL_* and MNT_* parameters over a replaceable Calibration (the pipeline reads it per frame)."""

    def __init__(self, calibration: Calibration, install: Callable[[Calibration], None]) -> None:
        self.calibration = calibration
        self._install = install

    def _rebuild(self, **changes: Any) -> None:
        cal = self.calibration
        board: Board = dataclasses.replace(cal.board, **changes)
        self.calibration = board.calibration(cal.accel_range)
        self._install(self.calibration)

    def _axis_param(self, channel: int, field: str) -> Param:
        sensor = "A" if channel < 3 else "W"
        axis = AXES[channel % 3]
        unit = "V" if field == "bias_v" else ("g/V" if channel < 3 else "deg/s/V")

        def get() -> float:
            return getattr(self._triple(channel)[channel % 3], field)

        def apply(value: float) -> None:
            if field == "k" and value == 0:
                raise ValueError("k must not be zero")
            triple = list(self._triple(channel))
            triple[channel % 3] = dataclasses.replace(triple[channel % 3], **{field: value})
            if channel < 3:
                self._rebuild(accel={**self.calibration.board.accel, self.calibration.accel_range: tuple(triple)})
            else:
                self._rebuild(gyro=tuple(triple))

        what = "accelerometer" if channel < 3 else "gyro"
        doc = (f"{what} {axis} zero-{'g' if channel < 3 else 'rate'} voltage" if field == "bias_v"
               else f"{what} {axis} scale: value = k * (volts - bias)")
        lo, hi = (0.0, self.calibration.board.vref_v) if field == "bias_v" else (-1e5, 1e5)
        name = f"CAL_{sensor}{axis.upper()}_{'BIAS' if field == 'bias_v' else 'K'}"
        return Param(name, REAL32, unit, doc, get, apply, lo, hi, group="range" if channel < 3 else "board")

    def _triple(self, channel: int):
        cal = self.calibration
        return cal.board.accel[cal.accel_range] if channel < 3 else cal.board.gyro

    def params(self) -> list[Param]:
        out = [self._axis_param(ch, field) for ch in range(6) for field in ("bias_v", "k")]
        out.append(Param("CAL_ACC_RANGE_G", REAL32, "g", "accelerometer g-select range in use (--accel-range)",
                         lambda: float(self.calibration.accel_range.rstrip("g")), None))
        out.append(Param("MNT_AXES", INT32, "", "body x, y, z from board axes, digit per axis: 123 as is, 213 "
                         "swaps x and y", self._get_axes, self._set_axes, 123, 321, group="board",
                         values=tuple((p, "body x, y, z = board " + ", ".join(AXES[int(d) - 1] for d in str(p)))
                                      for p in MOUNT_PERMUTATIONS)))
        out.append(Param("MNT_SIGNS", INT32, "", "body axes negated: bit 0, 1, 2 for x, y, z", self._get_signs,
                         self._set_signs, 0, 7, group="board",
                         bits=tuple((i, f"body {axis} negated") for i, axis in enumerate(AXES))))
        out += [self._trim_param(i, angle) for i, angle in enumerate(("ROLL", "PITCH"))]
        return out

    def _trim_param(self, index: int, angle: str) -> Param:
        def get() -> float:
            return self.calibration.board.level_trim_deg[index]

        def apply(value_deg: float) -> None:
            trim = list(self.calibration.board.level_trim_deg)
            trim[index] = float(value_deg)
            self._rebuild(level_trim_deg=(trim[0], trim[1]))

        return Param(f"MNT_TRIM_{angle}", REAL32, "deg", f"{angle.lower()} of the board in the vehicle, taken "
                     "out so a level vehicle reads level (set by the ground station's level horizon)",
                     get, apply, -MAX_TRIM_DEG, MAX_TRIM_DEG, group="board")

    def _get_axes(self) -> float:
        a = [board_axis + 1 for board_axis, _ in self.calibration.board.mounting]
        return float(a[0] * 100 + a[1] * 10 + a[2])

    def _get_signs(self) -> float:
        return float(sum(1 << i for i, (_, sign) in enumerate(self.calibration.board.mounting) if sign < 0))

    def _set_axes(self, value: float) -> None:
        if int(value) not in MOUNT_PERMUTATIONS:
            raise ValueError(f"{int(value)} is not one of {', '.join(map(str, MOUNT_PERMUTATIONS))}")
        digits = [int(d) - 1 for d in str(int(value))]
        signs = [sign for _, sign in self.calibration.board.mounting]
        self._rebuild(mounting=tuple(zip(digits, signs, strict=True)))

    def _set_signs(self, value: float) -> None:
        bits = int(value)
        axes = [axis for axis, _ in self.calibration.board.mounting]
        self._rebuild(mounting=tuple((axis, -1 if bits >> i & 1 else 1) for i, axis in enumerate(axes)))


# How a settings field becomes a 16-character name: units go (the unit is the
# parameter's metadata), long words shorten.
_UNIT_TOKENS = {"hz", "s", "s2", "deg", "deg2", "dps", "dps2", "g", "per", "v", "rad"}
_SHORT_WORDS = {"accel": "ACC", "lowpass": "LPF", "tolerance": "TOL", "vibration": "VIB", "window": "WIN",
                "initial": "INIT", "average": "AVG", "startup": "START", "error": "ERR", "limit": "LIM",
                "still": "STL", "angle": "ANG", "manoeuvre": "MAN", "constant": "CONST", "threshold": "THR",
                "magnitude": "MAG"}


def estimator_param_name(field_name: str) -> str:
    """``still_max_rate_dps`` → ``EST_STL_MAX_RATE``."""
    words = field_name.split("_")
    while len(words) > 1 and words[-1] in _UNIT_TOKENS:
        words.pop()
    return "EST_" + "_".join(_SHORT_WORDS.get(w, w.upper()) for w in words)


def estimator_params(estimator: Any) -> list[Param]:
    """EST_* from the estimator's settings dataclass (field names carry units; metadata bounds them)."""
    settings = getattr(estimator, "settings", None)
    if settings is None or not dataclasses.is_dataclass(settings):
        return []
    out = []
    for f in dataclasses.fields(settings):
        meta = f.metadata
        name = meta.get("param") or estimator_param_name(f.name)
        kind = INT32 if f.type in ("int", int, "bool", bool) else REAL32

        def get(field: str = f.name) -> float:
            return float(getattr(estimator.settings, field))

        def apply(value: float, field: str = f.name, kind: int = kind) -> None:
            estimator.configure(dataclasses.replace(estimator.settings, **{field: int(value) if kind == INT32
                                                                          else value}))

        out.append(Param(name, kind, meta.get("unit", ""), meta.get("doc", f.name), get,
                         apply if hasattr(estimator, "configure") else None,
                         meta.get("min", float("-inf")), meta.get("max", float("inf"))))
    return out


def rate_params(defaults_hz: dict[str, float], set_default: Callable[[str, float], None]) -> list[Param]:
    """SR_*: each message's rate on every link (a link's own MAV_CMD_SET_MESSAGE_INTERVAL comes on top)."""
    def param(name: str) -> Param:
        return Param(RATE_PARAM_NAMES[name], REAL32, "Hz", f"{name} messages per second, 0 off",
                     lambda: defaults_hz[name], lambda hz: set_default(name, hz), 0.0, 1000.0)
    return [param(name) for name in RATE_PARAM_NAMES]
