"""The parameter overrides file: what a ground station set, kept for the next start.

A change is written with write, fsync, rename (a crash never leaves half a file). Saving is off the
live loop: changes are coalesced and written by a background thread once they have been quiet for
:data:`SAVE_QUIET_S` (at most :data:`SAVE_LATEST_S` after the first of a burst), so a ground station
that sets a thousand values a second costs one write, not a thousand fsyncs on the per-frame path.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

import yaml

from fusion import validation as check
from fusion.yamlfile import parse_yaml, read_text, write_atomically
from gateway.errors import UserError

log = logging.getLogger("imu-gateway")

SAVE_QUIET_S = 0.3      # a change is saved once no other came for this long …
SAVE_LATEST_S = 1.0     # … or this long after the first unsaved one, whichever is first
_STALE_TMP_S = 10.0     # a temporary file this old is left by a killed gateway, not being written

Overrides = dict[str, dict[str, Any]]   # {"calibration": {board key: {name: value}}, "settings": {name: value}}


class ParamsFileError(UserError):
    """An overrides file that cannot be read or written."""


def default_params_path(config_path: str | None) -> str:
    """Next to the config file; without one, in the user's config folder."""
    if config_path:
        p = Path(config_path)
        return str(p.with_name(p.stem + ".params.yaml"))
    base = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return str(base / "imu-gateway" / "params.yaml")


def read_overrides(path: Path) -> dict[str, Any]:
    """The file's ``settings`` and ``calibration`` mappings, checked; a clear error where they are not."""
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


class OverridesFile:
    """One overrides file, shared by every board: each run reads and replaces only its own board's part."""

    def __init__(self, path: str) -> None:
        self.path = path

    def values(self, calibration_keys: list[str]) -> dict[str, Any] | None:
        """The settings and these boards' calibration values in the file (None: no file yet)."""
        path = Path(self.path)
        if not path.exists():
            return None
        data = read_overrides(path)
        values = dict(data.get("settings") or {})
        for key in calibration_keys:
            values.update((data.get("calibration") or {}).get(key) or {})
        return values

    def write(self, mine: Overrides) -> None:
        """Atomically replace the file with ``mine``, keeping other boards' calibrations in it."""
        path = Path(self.path)
        try:
            data = read_overrides(path) if path.exists() else {}
        except ParamsFileError as exc:
            # someone broke the file while we ran: keep the value in memory, leave their file alone
            log.error("%s; the change applies until restart", exc)
            return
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
        """Delete ``.NAME.*.tmp`` files a killed gateway left beside the file; returns how many."""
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


class Saver:
    """Writes the overrides file on a thread of its own, coalescing changes (see the module's docstring).

    The loop thread only snapshots the overrides (a few dict operations) when a save is due; the thread
    does the YAML, the write and the fsyncs.
    """

    def __init__(self, snapshot: Callable[[], Overrides], file: OverridesFile) -> None:
        self.snapshot = snapshot
        self.file = file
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
                self.file.write(self.snapshot())
            except Exception:  # the gateway must go on: the values stay in memory, the next change retries
                log.exception("parameters file %s: saving failed", self.file.path)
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
