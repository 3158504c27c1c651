"""A serial port through pyserial (``/dev/rfcomm0,115200``): Bluetooth SPP, XBee, USB."""

from __future__ import annotations

import logging
import time

import serial

from gateway.links.base import LinkError

log = logging.getLogger("imu-gateway")
_RETRY_S = 1.0


class SerialLink:
    """Reopens the port once a second when it vanishes (a Bluetooth link dropping)."""

    at_end = False
    realtime = True

    def __init__(self, device: str, baud: int) -> None:
        self.name = f"{device},{baud}"
        self.device, self.baud = device, baud
        self.reconnects = 0
        self._next_try = 0.0
        try:
            self._port: serial.Serial | None = self._open()
        except serial.SerialException as exc:
            raise LinkError(f"serial port {device}: {_reason(exc)}") from None
        except ValueError as exc:
            raise LinkError(f"serial port {device}: bad setting ({exc})") from None

    def _open(self) -> serial.Serial:
        return serial.Serial(self.device, self.baud, timeout=0)

    def read(self, timeout_s: float) -> bytes:
        if self._port is None and not self._reopen():
            time.sleep(timeout_s)
            return b""
        port = self._port
        try:
            port.timeout = timeout_s
            first = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            return first + (port.read(waiting) if waiting else b"")
        except (serial.SerialException, OSError) as exc:
            log.error("serial port %s lost: %s; retrying every %.0f s", self.device, _reason(exc), _RETRY_S)
            self._drop()
            return b""

    def _reopen(self) -> bool:
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + _RETRY_S
        try:
            self._port = self._open()
        except (serial.SerialException, OSError, ValueError):
            return False
        self.reconnects += 1
        log.info("serial port %s back", self.device)
        return True

    def _drop(self) -> None:
        try:
            self._port.close()
        except (serial.SerialException, OSError):
            pass
        self._port = None
        self._next_try = time.monotonic() + _RETRY_S

    def close(self) -> None:
        if self._port is not None:
            self._port.close()
            self._port = None


def _reason(exc: Exception) -> str:
    errno_text = getattr(exc, "strerror", None)
    return errno_text or str(exc)
