"""A serial-to-TCP bridge (``tcp:HOST:PORT``), as ser2net or an ESP-Link serve a serial port."""

from __future__ import annotations

import select
import socket

from gateway.links.base import LinkError, Reconnecting

_CONNECT_TIMEOUT_S = 3.0


class TcpLink(Reconnecting):
    """Reconnects once a second when the bridge closes the connection."""

    def __init__(self, host: str, port: int) -> None:
        super().__init__(f"tcp:{host}:{port}")
        self.address = (host, port)
        try:
            self._handle = self._open()
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot connect ({exc.strerror or exc})") from None

    def _open(self) -> socket.socket:
        sock = socket.create_connection(self.address, timeout=_CONNECT_TIMEOUT_S)
        sock.setblocking(False)
        return sock

    def read(self, timeout_s: float) -> bytes:
        sock = self._handle_or_wait(timeout_s)
        if sock is None:
            return b""
        try:
            ready, _, _ = select.select([sock], [], [], timeout_s)
            if not ready:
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
