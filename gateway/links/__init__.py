"""Byte sources, one module each, opened from a source string (pymavlink/MAVProxy syntax)."""

from __future__ import annotations

from fusion.boards import Calibration
from fusion.sim import SCENARIOS
from gateway.addresses import parse_host_port
from gateway.links.base import Link, LinkError
from gateway.links.file import FileLink
from gateway.links.serial_port import SerialLink
from gateway.links.sim import SimLink
from gateway.links.tcp import TcpLink
from gateway.links.udp import UdpInLink

SOURCE_FORMS = "sim, DEVICE,BAUD (e.g. /dev/rfcomm0,115200), tcp:HOST:PORT, udpin:HOST:PORT or file:PATH"


def open_link(source: str, calibration: Calibration, rate_hz: float, wait: bool = True) -> Link:
    """A link from ``--source``; LinkError with what was wrong and the forms accepted.

    ``wait``: a serial device or TCP bridge missing at start is waited for (else LinkError).
    """
    if source == "sim" or source.startswith("sim:"):
        scenario = source.partition(":")[2] or "flight"
        if scenario not in SCENARIOS:
            raise LinkError(f"source {source!r}: unknown scenario (choose {', '.join(SCENARIOS)})")
        return SimLink(calibration, rate_hz, scenario)
    if source.startswith("tcp:"):
        return TcpLink(*parse_host_port(source[4:], f"source {source!r}", LinkError), wait=wait)
    if source.startswith("udpin:"):
        return UdpInLink(*parse_host_port(source[6:], f"source {source!r}", LinkError))
    if source.startswith("file:") and len(source) > 5:
        return FileLink(source[5:])
    device, sep, baud = source.rpartition(",")
    if sep and device:
        if not baud.isdigit() or int(baud) <= 0:
            raise LinkError(f"source {source!r}: baud rate {baud!r} is not a positive whole number")
        return SerialLink(device, int(baud), wait=wait)
    raise LinkError(f"source {source!r} not understood: use {SOURCE_FORMS}")


__all__ = ["Link", "LinkError", "open_link", "SOURCE_FORMS"]
