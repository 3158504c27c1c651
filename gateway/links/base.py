"""The byte-source interface: a link gives bytes, or nothing before its timeout."""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from typing import Any, Protocol

from gateway.errors import UserError

log = logging.getLogger("imu-gateway")


class LinkError(UserError):
    """A source that cannot be opened, named with the reason."""


class Recorder(Protocol):
    """A capture being written as the link is read (``run --record``): what the web view shows of it."""

    path: str

    @property
    def failed(self) -> bool:
        """The disk failed and recording stopped (the gateway went on)."""

    @property
    def chunks(self) -> int: ...


class Source(Protocol):
    """What ``serve`` and the web view need of what is played: a live link, or a recording played back."""

    @property
    def name(self) -> str: ...

    @property
    def reconnects(self) -> int:
        """Times the link was (re)opened after a loss or a wait at start (0 for a recording)."""

    @property
    def recorder(self) -> Recorder | None:
        """Where the bytes read are recorded (``run --record``), or None."""

    def close(self) -> None: ...


class Link(Source, Protocol):
    """What the live loop reads from (read-only members, so wrappers such as the recorder fit)."""

    @property
    def at_end(self) -> bool:
        """True once a finite source (a file) has nothing more to give."""

    @property
    def realtime(self) -> bool:
        """Bytes come at the IMU's own pace (a port, a socket, the simulator); a file's come at once,
        so the live loop paces it on the sample clock."""

    @property
    def connected(self) -> bool:
        """False while a device or bridge is away (lost, or not there yet at start)."""

    def read(self, timeout_s: float) -> bytes:
        """What arrived, or b"" after ``timeout_s`` with nothing; never raises on a lost link.

        ``timeout_s`` 0 takes what is there without waiting (the live loop has waited on ``fileno``).
        """

    def fileno(self) -> int | None:
        """The descriptor the live loop waits on; None for a source without one (the simulator, a
        file) or while a device is away."""


class Reconnecting(ABC):
    """A link that reopens its device or connection once a second after losing it.

    Subclasses say how to open (``_open``), what a failed open raises (``_OPEN_ERRORS``) and
    how to close (``_close_handle``); ``read`` gets the handle from ``_handle_or_wait``.
    """

    at_end = False
    realtime = True
    recorder = None
    RETRY_S = 1.0
    _OPEN_ERRORS: tuple[type[Exception], ...] = (OSError,)

    def __init__(self, name: str) -> None:
        self.name = name
        self.reconnects = 0
        self._next_try = 0.0
        self._handle: Any = None

    @abstractmethod
    def _open(self) -> Any:
        """The device or connection, opened; raises one of ``_OPEN_ERRORS`` when it cannot be."""

    def _close_handle(self, handle: Any) -> None:
        handle.close()

    @property
    def connected(self) -> bool:
        return self._handle is not None

    def fileno(self) -> int | None:
        return self._handle.fileno() if self._handle is not None else None

    def _wait_from_start(self, reason: str) -> None:
        """The device or bridge is not there at start: say so once, then retry quietly, as MAVProxy
        waits for its master (a Bluetooth port not bound yet, a USB adapter plugged in late)."""
        log.warning("%s not available (%s): waiting for it, retrying every %.0f s (--no-wait exits instead)",
                    self.name, reason, self.RETRY_S)
        self._handle = None
        self._next_try = time.monotonic() + self.RETRY_S

    def _handle_or_wait(self, timeout_s: float) -> Any:
        """The open handle; after a loss, a reopen at most once a second, else a sleep and None."""
        if self._handle is not None:
            return self._handle
        now = time.monotonic()
        if now >= self._next_try:
            self._next_try = now + self.RETRY_S
            try:
                self._handle = self._open()
            except self._OPEN_ERRORS:
                pass
            else:
                self.reconnects += 1
                log.info("%s open", self.name)
                return self._handle
        if timeout_s > 0:
            time.sleep(timeout_s)
        return None

    def _lost(self, reason: str) -> None:
        log.error("%s lost: %s; retrying every %.0f s", self.name, reason, self.RETRY_S)
        try:
            self._close_handle(self._handle)
        except self._OPEN_ERRORS:
            pass
        self._handle = None
        self._next_try = time.monotonic() + self.RETRY_S

    def close(self) -> None:
        if self._handle is not None:
            self._close_handle(self._handle)
            self._handle = None
