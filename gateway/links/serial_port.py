"""A serial port through pyserial (``/dev/rfcomm0,115200``): Bluetooth SPP, XBee, USB."""

from __future__ import annotations

import os
import select
import termios

import serial

from gateway.links.base import LinkError, Reconnecting

_READ_BYTES = 65536


class SerialLink(Reconnecting):
    """Reopens the port once a second when it vanishes (a Bluetooth link dropping).

    pyserial opens and configures the port (baud, 8N1, raw mode), once. Reads go straight to
    its non-blocking descriptor: ``Serial.read`` with a timeout set per read reconfigures the
    port (``tcgetattr``/``tcsetattr``, ~520 times a second at 510 Hz) and loops in Python, where
    the live loop has already waited on the descriptor and wants what is there in one call.
    """

    _OPEN_ERRORS = (serial.SerialException, OSError, ValueError, termios.error)

    def __init__(self, device: str, baud: int, wait: bool = True) -> None:
        """``wait``: a device missing at start is waited for; False raises LinkError as before."""
        super().__init__(f"{device},{baud}")
        self.device, self.baud = device, baud
        try:
            self._handle = self._open()
        except ValueError as exc:
            raise LinkError(f"serial port {device}: bad setting ({exc})") from None
        except (serial.SerialException, OSError) as exc:
            if not wait:
                raise LinkError(f"serial port {device}: {_reason(exc)}") from None
            self._wait_from_start(_reason(exc))

    def _open(self) -> serial.Serial:
        port = serial.Serial(self.device, self.baud, timeout=0)
        fd = port.fileno()
        os.set_blocking(fd, False)
        # VMIN 1 (pyserial leaves 0, timing reads with select): on the non-blocking descriptor a read
        # with nothing there then fails with EAGAIN, and an empty read means the device hung up;
        # with VMIN 0 both read as empty
        attrs = termios.tcgetattr(fd)
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 1, 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        return port

    def read(self, timeout_s: float) -> bytes:
        port = self._handle_or_wait(timeout_s)
        if port is None:
            return b""
        fd = port.fileno()
        try:
            if timeout_s > 0 and not select.select([fd], [], [], timeout_s)[0]:
                return b""
            data = os.read(fd, _READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self._lost(_reason(exc))
            return b""
        if not data:   # readable with nothing to read: the device hung up
            self._lost("the device hung up")
        return data


def _reason(exc: Exception) -> str:
    errno_text = getattr(exc, "strerror", None)
    return errno_text or str(exc)
