"""A serial-to-TCP bridge (``tcp:HOST:PORT``), as ser2net or an ESP-Link serve a serial port."""

from __future__ import annotations

import select
import socket

from gateway.links.base import LinkError, Reconnecting

# short: a reconnect attempt blocks the live loop this long at most (heartbeats wait meanwhile)
_CONNECT_TIMEOUT_S = 0.5


class TcpLink(Reconnecting):
    """Reconnects once a second when the bridge closes the connection."""

    def __init__(self, host: str, port: int, wait: bool = True) -> None:
        """``wait``: a bridge not up at start is waited for; False raises LinkError as before."""
        super().__init__(f"tcp:{host}:{port}")
        self.address = (host, port)
        try:
            self._handle = self._open()
        except OSError as exc:
            if not wait:
                raise LinkError(f"{self.name}: cannot connect ({exc.strerror or exc})") from None
            self._wait_from_start(f"cannot connect: {exc.strerror or exc}")

    def _open(self) -> socket.socket:
        sock = socket.create_connection(self.address, timeout=_CONNECT_TIMEOUT_S)
        sock.setblocking(False)
        return sock

    def read(self, timeout_s: float) -> bytes:
        sock = self._handle_or_wait(timeout_s)
        if sock is None:
            return b""
        try:
            if timeout_s > 0 and not select.select([sock], [], [], timeout_s)[0]:
                return b""
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self._lost(exc.strerror or str(exc))
            return b""
        if not data:
            self._lost("closed by the bridge")
        return data
