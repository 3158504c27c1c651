"""Bytes arriving as UDP datagrams (``udpin:HOST:PORT``), as a WiFi serial bridge sends them."""

from __future__ import annotations

import select
import socket

from gateway.links.base import LinkError


class UdpInLink:
    at_end = False
    connected = True
    realtime = True
    reconnects = 0
    recorder = None

    def __init__(self, host: str, port: int) -> None:
        self.name = f"udpin:{host}:{port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"{self.name}: cannot listen ({exc.strerror or exc})") from None
        self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self, timeout_s: float) -> bytes:
        if timeout_s > 0 and not select.select([self._sock], [], [], timeout_s)[0]:
            return b""
        chunks: list[bytes] = []
        while len(chunks) < 256:
            try:
                chunks.append(self._sock.recv(65536))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
        return b"".join(chunks)

    def close(self) -> None:
        self._sock.close()
