"""A serial-to-TCP bridge (``tcp:HOST:PORT``), as ser2net or an ESP-Link serve a serial port."""

from __future__ import annotations

import logging
import select
import socket
import time

from gateway.links.base import LinkError

log = logging.getLogger("imu-gateway")
_RETRY_S = 1.0
_CONNECT_TIMEOUT_S = 3.0


class TcpLink:
    """Reconnects once a second when the bridge closes the connection."""

    at_end = False
    realtime = True

    def __init__(self, host: str, port: int) -> None:
        self.name = f"tcp:{host}:{port}"
        self.address = (host, port)
        self.reconnects = 0
        self._next_try = 0.0
        try:
            self._sock: socket.socket | None = self._connect()
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot connect ({exc.strerror or exc})") from None

    def _connect(self) -> socket.socket:
        sock = socket.create_connection(self.address, timeout=_CONNECT_TIMEOUT_S)
        sock.setblocking(False)
        return sock

    def read(self, timeout_s: float) -> bytes:
        if self._sock is None and not self._reconnect():
            time.sleep(timeout_s)
            return b""
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout_s)
            if not ready:
                return b""
            data = self._sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            data, reason = b"", exc.strerror or str(exc)
        else:
            reason = "closed by the bridge"
        if not data:
            log.error("%s lost: %s; retrying every %.0f s", self.name, reason, _RETRY_S)
            self._sock.close()
            self._sock = None
            self._next_try = time.monotonic() + _RETRY_S
        return data

    def _reconnect(self) -> bool:
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + _RETRY_S
        try:
            self._sock = self._connect()
        except OSError:
            return False
        self.reconnects += 1
        log.info("%s back", self.name)
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
