"""What remote peers can make the gateway write: their text escaped, their lines rate-limited per reason.

A peer chooses the bytes of a parameter name, a STATUSTEXT, an FTP path:
logged or echoed as they are, a newline or an ANSI escape in one forges a
log line or repaints a terminal. :func:`escape_peer_text` keeps printable
ASCII and writes every other byte as ``\\xNN``.

A peer also chooses how often it triggers a line: 10,000 datagrams from 200
ports must not write 17,500 lines. :data:`peer_log` logs the first line of
each reason at once, then counts; once :data:`SUMMARY_S` has passed, the
next line of that reason, or the next :meth:`PeerLog.flush` (the MAVLink
service calls it on every poll), writes one summary with the count and the
last of the lines it held back.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

SUMMARY_S = 10.0
_PRINTABLE = frozenset(range(0x20, 0x7F))


def escape_peer_text(text: str | bytes) -> str:
    """``text`` with printable ASCII kept and every other byte (of its UTF-8) as ``\\xNN``: one safe line."""
    data = text.encode("utf-8", "surrogateescape") if isinstance(text, str) else bytes(text)
    if all(b in _PRINTABLE for b in data):
        return data.decode("ascii")
    return "".join(chr(b) if b in _PRINTABLE else f"\\x{b:02x}" for b in data)


@dataclass
class _Reason:
    level: int
    window_start_s: float
    held: int = 0
    last: str = ""


class PeerLog:
    """A logger for the lines remote peers can trigger: per reason, the first line, then a summary per window."""

    def __init__(self, logger: logging.Logger, summary_s: float = SUMMARY_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.summary_s = summary_s
        self.clock = clock
        self._reasons: dict[str, _Reason] = {}
        self._lock = threading.Lock()    # the web view's threads log through it too

    def info(self, reason: str, msg: str, *args: Any) -> None:
        self.log(logging.INFO, reason, msg, *args)

    def warning(self, reason: str, msg: str, *args: Any) -> None:
        self.log(logging.WARNING, reason, msg, *args)

    def exception(self, reason: str, msg: str, *args: Any) -> None:
        """An error with its traceback the first time; the repeats are counted like any other line."""
        self.log(logging.ERROR, reason, msg, *args, exc_info=True)

    def log(self, level: int, reason: str, msg: str, *args: Any, exc_info: bool = False) -> None:
        """``msg % args`` under ``reason`` (a fixed text naming the kind of line, never peer text)."""
        now = self.clock()
        with self._lock:
            entry = self._reasons.get(reason)
            if entry is not None and now - entry.window_start_s < self.summary_s:
                entry.held += 1
                entry.last = msg % args if args else msg
                return
            self._reasons[reason] = _Reason(level, now)
        if entry is not None and entry.held:
            self._summarise(reason, entry)
        self.logger.log(level, msg, *args, exc_info=exc_info)

    def flush(self) -> None:
        """Write the summaries that are due (held lines whose window has passed)."""
        now = self.clock()
        with self._lock:
            due = [(reason, entry) for reason, entry in self._reasons.items()
                   if now - entry.window_start_s >= self.summary_s]
            for reason, _ in due:
                del self._reasons[reason]
        for reason, entry in due:
            if entry.held:
                self._summarise(reason, entry)

    def _summarise(self, reason: str, entry: _Reason) -> None:
        self.logger.log(entry.level, "%s: %d more in the last %.0f s (the last: %s)", reason, entry.held,
                        self.summary_s, entry.last)


peer_log = PeerLog(logging.getLogger("imu-gateway"))
