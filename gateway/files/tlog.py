"""MAVLink telemetry logs: reading them packet by packet, and writing them in rotated parts.

A tlog is each packet after its 8-byte big-endian timestamp in µs. This
module is the format's one owner: ``TlogWriter`` writes it (an output
endpoint, ``--out tlog:PATH``), ``RotatingTlogWriter`` cuts it into parts,
``iter_packets`` reads it back. Packets are cut by
their MAVLink length fields, with no dialect needed, so any tlog replays.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import struct
from typing import BinaryIO, Hashable, Iterator

from gateway.errors import EndpointError

log = logging.getLogger("imu-gateway")

_STAMP = struct.Struct(">Q")
_V1, _V2 = 0xFE, 0xFD
_V1_OVERHEAD = 8          # magic, len, seq, sys, comp, msgid, 2 CRC
_V2_OVERHEAD = 12         # magic, len, incompat, compat, seq, sys, comp, 3 msgid, 2 CRC
_V2_SIGNATURE = 13
_V2_SIGNED = 0x01
_SIZE = re.compile(r"(\d+(?:\.\d+)?)([kmg]?)b?")
_SIZE_UNITS = {"": 1.0, "k": 1e3, "m": 1e6, "g": 1e9}
_TIME = re.compile(r"(\d+(?:\.\d+)?)(s|min|h)")
_TIME_UNITS = {"s": 1.0, "min": 60.0, "h": 3600.0}
# the smallest part a size rotation makes ("64k" in the size syntax): below it, a file every few packets
MIN_PART_BYTES = 64_000


def iter_packets(file: BinaryIO, path: str) -> Iterator[tuple[int, bytes]]:
    """``(time_us, packet)`` for every whole packet; a damaged or cut tail is warned about."""
    offset = 0
    while True:
        head = file.read(_STAMP.size + 2)
        if not head:
            return
        if len(head) == _STAMP.size + 2 and head[8] in (_V1, _V2):
            (time_us,) = _STAMP.unpack_from(head)
            magic, length = head[8], head[9]
            if magic == _V1:
                size = length + _V1_OVERHEAD
            else:
                flags = file.read(1)
                head += flags
                size = length + _V2_OVERHEAD + (_V2_SIGNATURE if flags and flags[0] & _V2_SIGNED else 0)
            rest = file.read(size - (len(head) - _STAMP.size))
            packet = head[_STAMP.size:] + rest
            if len(packet) == size:
                yield time_us, packet
                offset += _STAMP.size + size
                continue
        tail = file.seek(0, os.SEEK_END) - offset
        log.warning("%s: no whole MAVLink packet at byte %d; the last %d bytes are ignored", path, offset, tail)
        return


class TlogWriter:
    """A MAVLink telemetry log: each packet after its 8-byte big-endian µs timestamp."""

    signed_listeners_only = False
    admission = None

    def __init__(self, url: str, path: str) -> None:
        self.url = url
        self.send_errors = 0
        try:
            self.file = open(path, "wb")
        except OSError as exc:
            raise EndpointError(f"{url}: cannot write {path} ({exc.strerror})") from None

    def send(self, packet: bytes, time_us: int) -> None:
        try:
            self.file.write(_STAMP.pack(time_us) + packet)
        except (OSError, ValueError):
            self.send_errors += 1

    def send_to(self, packet: bytes, time_us: int, client: Hashable) -> None:
        self.send(packet, time_us)

    def poll(self) -> list[tuple[bytes, Hashable]]:
        try:
            self.file.flush()
        except OSError:
            self.send_errors += 1
        return []

    def selectables(self) -> list[socket.socket]:
        return []         # nothing arrives on a file: its poll flushes, at housekeeping

    def trust(self, client: Hashable) -> None:
        pass

    def close(self) -> None:
        try:
            self.file.close()
        except OSError as exc:
            log.error("%s: closing the log failed (%s)", self.url, exc.strerror)


class RotatingTlogWriter:
    """A tlog in parts ``NAME-0001.tlog``, ``NAME-0002.tlog``…, each at most ``max_bytes`` or ``max_s`` long.

    Parts are cut at packet boundaries on the packets' own timestamps (the
    sample clock), so a replay rotates at the same packets every time. A
    size below ``MIN_PART_BYTES`` is refused and no part is left empty. If
    the next part cannot be opened, that is logged once and the current part
    goes on growing: no packet is lost to a failed rotation.
    """

    signed_listeners_only = False
    admission = None

    def __init__(self, url: str, path: str, max_bytes: int | None = None, max_s: float | None = None) -> None:
        if max_bytes is None and max_s is None:
            raise EndpointError(f"{url}: rotation needs a size or a time")
        if max_bytes is not None and max_bytes < MIN_PART_BYTES:
            raise EndpointError(f"{url}: parts of {max_bytes} bytes would make a file every few packets: "
                                f"size must be at least {MIN_PART_BYTES // 1000}k")
        self.url = url
        self.max_bytes, self.max_us = max_bytes, None if max_s is None else int(max_s * 1e6)
        self._stem, self._ext = os.path.splitext(path)
        self._ext = self._ext or ".tlog"
        self.part = 1
        self._closed_errors = 0
        self._writer = TlogWriter(url, self._part_path(self.part))
        self._bytes = 0
        self._first_us: int | None = None
        self._rotating = True

    def _part_path(self, part: int) -> str:
        return f"{self._stem}-{part:04d}{self._ext}"

    @property
    def send_errors(self) -> int:
        return self._closed_errors + self._writer.send_errors

    def send(self, packet: bytes, time_us: int) -> None:
        size = _STAMP.size + len(packet)
        first_us = time_us if self._first_us is None else self._first_us
        if self._bytes and self._rotating and (
                (self.max_bytes is not None and self._bytes + size > self.max_bytes) or
                (self.max_us is not None and time_us - first_us >= self.max_us)):
            self._rotate()
        if self._first_us is None:
            self._first_us = time_us
        self._writer.send(packet, time_us)
        self._bytes += size

    def send_to(self, packet: bytes, time_us: int, client: Hashable) -> None:
        self.send(packet, time_us)    # a log has no clients: a reply is logged like the rest

    def _rotate(self) -> None:
        try:
            writer = TlogWriter(self.url, self._part_path(self.part + 1))
        except EndpointError as exc:
            log.error("%s; rotation stops, %s goes on growing", exc, self._part_path(self.part))
            self._rotating = False
            return
        self._closed_errors += self._writer.send_errors
        self._writer.close()
        self._writer = writer
        self.part += 1
        self._bytes, self._first_us = 0, None

    def poll(self) -> list[tuple[bytes, Hashable]]:
        return self._writer.poll()

    def selectables(self) -> list[socket.socket]:
        return []

    def trust(self, client: Hashable) -> None:
        pass

    def close(self) -> None:
        self._writer.close()


def _parse_quantity(text: str, pattern: re.Pattern[str], units: dict[str, float], url: str,
                    example: str) -> float:
    match = pattern.fullmatch(text.strip().lower())
    value = float(match.group(1)) * units[match.group(2)] if match else 0.0
    if not value > 0:
        raise EndpointError(f"{url}: {text!r} not understood (e.g. {example})")
    return value


def open_tlog(url: str, spec: str) -> TlogWriter | RotatingTlogWriter:
    """``PATH`` or ``PATH?size=100M&time=1h`` (either or both) from a ``tlog:`` output URL."""
    path, _, query = spec.partition("?")
    if not query:
        return TlogWriter(url, path)
    options: dict[str, str] = {}
    for item in query.split("&"):
        key, sep, value = item.partition("=")
        if not sep or key not in ("size", "time") or not value:
            raise EndpointError(f"{url}: option {item!r} not understood: use size=SIZE and/or time=TIME")
        options[key] = value
    return RotatingTlogWriter(
        url, path,
        max_bytes=int(_parse_quantity(options["size"], _SIZE, _SIZE_UNITS, url, "500k, 100M, 2G"))
        if "size" in options else None,
        max_s=_parse_quantity(options["time"], _TIME, _TIME_UNITS, url, "90s, 30min, 1h")
        if "time" in options else None)
