"""The byte-source interface: a link gives bytes, or nothing before its timeout."""

from __future__ import annotations

from typing import Protocol

from gateway.errors import UserError


class LinkError(UserError):
    """A source that cannot be opened, named with the reason."""


class Link(Protocol):
    name: str
    # True once a finite source (a file) has nothing more to give
    at_end: bool
    # bytes come at the IMU's own pace (a port, a socket, the simulator); a file's come at once,
    # so the live loop paces it on the sample clock
    realtime: bool
    # times the link was lost and reopened
    reconnects: int

    def read(self, timeout_s: float) -> bytes:
        """What arrived, or b"" after ``timeout_s`` with nothing; never raises on a lost link."""

    def close(self) -> None: ...
