"""A serial port through pyserial (``/dev/rfcomm0,115200``): Bluetooth SPP, XBee, USB."""

from __future__ import annotations

import serial

from gateway.links.base import LinkError, Reconnecting


class SerialLink(Reconnecting):
    """Reopens the port once a second when it vanishes (a Bluetooth link dropping)."""

    _OPEN_ERRORS = (serial.SerialException, OSError, ValueError)

    def __init__(self, device: str, baud: int) -> None:
        super().__init__(f"{device},{baud}")
        self.device, self.baud = device, baud
        try:
            self._handle = self._open()
        except serial.SerialException as exc:
            raise LinkError(f"serial port {device}: {_reason(exc)}") from None
        except ValueError as exc:
            raise LinkError(f"serial port {device}: bad setting ({exc})") from None

    def _open(self) -> serial.Serial:
        return serial.Serial(self.device, self.baud, timeout=0)

    def read(self, timeout_s: float) -> bytes:
        port = self._handle_or_wait(timeout_s)
        if port is None:
            return b""
        try:
            port.timeout = timeout_s
            first = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            return first + (port.read(waiting) if waiting else b"")
        except (serial.SerialException, OSError) as exc:
            self._lost(_reason(exc))
            return b""


def _reason(exc: Exception) -> str:
    errno_text = getattr(exc, "strerror", None)
    return errno_text or str(exc)
