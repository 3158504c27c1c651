"""The capture format: the raw serial bytes of a flight with their arrival times.

Layout (all integers little-endian)::

    magic        8 bytes  b"\\x89IMUCAP\\n"
    header_len   u32      length of the JSON header that follows
    header       JSON     {"format_version": 1, "board", "accel_range", "protocol",
                           "frame_variant", "rate_hz", "start_unix_s", "gateway_version"}
    chunk*       arrival_s f64 (s since the capture started, monotonic clock)
                 length    u32
                 crc32     u32 of the payload
                 payload   `length` bytes exactly as the link delivered them

A live recording gathers the link's reads for up to ``COALESCE_S`` (50 ms)
into one chunk stamped with the arrival of its last read: one chunk per
read would cost a 16-byte header per 12-byte frame and a ``write`` per
frame. Each chunk goes to the operating system in one ``write`` at the
first read 50 ms after its first, data or not (the live loop reads at
least every 50 ms), so a gateway killed with SIGKILL loses at most the chunk it was
gathering: the bytes of the last 50 ms of reads. A chunk cut by a crash
or power loss is incomplete, and readers stop there with a warning. The
CRC tells a torn chunk from a complete one. A chunk whose arrival time no
recording gives (not a number, negative, far back or far ahead of the
chunks before it) is damage too: the CRC does not cover the header.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import time
import zlib
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, BinaryIO, Iterator

from fusion import validation as check
from gateway import __version__
from gateway.errors import UserError
from gateway.links.base import Link

if TYPE_CHECKING:   # the type only: reading files does not import the config (nor, through it, the MAVLink layer)
    from gateway.config import GatewayConfig

log = logging.getLogger("imu-gateway")

MAGIC = b"\x89IMUCAP\n"
FORMAT_VERSION = 1
_HEADER_LEN = struct.Struct("<I")
_CHUNK = struct.Struct("<dII")
# a header longer than this is not a capture header: the file is damaged
_MAX_HEADER_BYTES = 1 << 16
# how often the writer checks that its file still has a name in a folder
_LINK_CHECK_S = 1.0
# a live recording's reads go into one chunk for this long (s)
COALESCE_S = 0.05
# arrival times come from a monotonic clock: a chunk further back than this (s) behind the
# latest one, or further ahead than a day, is damage, not a recording
_MAX_BACKWARDS_S = 2.0
_MAX_GAP_S = 86400.0


@dataclass(frozen=True)
class CaptureHeader:
    """What a capture says of itself: enough to replay it with the settings it was recorded with."""

    board: str
    accel_range: str
    protocol: int
    frame_variant: int | None
    rate_hz: float
    start_unix_s: float
    gateway_version: str = __version__
    format_version: int = FORMAT_VERSION

    @classmethod
    def for_config(cls, cfg: GatewayConfig, start_unix_s: float) -> "CaptureHeader":
        """The header of a recording made with ``cfg``, started at ``start_unix_s`` (wall clock)."""
        return cls(cfg.board, cfg.accel_range, cfg.protocol, cfg.frame_variant, cfg.rate_hz, start_unix_s)

    def encode(self) -> bytes:
        text = json.dumps(asdict(self), sort_keys=True).encode("utf-8")
        return MAGIC + _HEADER_LEN.pack(len(text)) + text

    def checked(self, path: str) -> "CaptureHeader":
        """This header, its every field of the type a reader relies on; UserError naming the field if not."""
        where = f"{path}: capture header"
        check.text(self.board, f"{where}: board", "a board name or path", error=UserError)
        check.text(self.accel_range, f"{where}: accel_range", "a range such as 4g", error=UserError)
        if self.protocol not in (1, 2) or isinstance(self.protocol, bool):
            raise UserError(f"{where}: protocol: expected 1 or 2, got {self.protocol!r}")
        if self.frame_variant not in (None, 9, 10) or isinstance(self.frame_variant, bool):
            raise UserError(f"{where}: frame_variant: expected null, 9 or 10, got {self.frame_variant!r}")
        check.number(self.rate_hz, f"{where}: rate_hz", above=0, error=UserError)
        check.number(self.start_unix_s, f"{where}: start_unix_s", error=UserError)
        check.text(self.gateway_version, f"{where}: gateway_version", "a version", error=UserError)
        return self


class CaptureWriter:
    """Appends chunks to a capture; a failing disk stops the recording, never the caller.

    ``write`` is called on the live path, so every error (disk full, device
    gone, the file's folder deleted) is logged once and recording stops;
    the gateway keeps publishing.
    """

    def __init__(self, path: str, header: CaptureHeader) -> None:
        self.path = path
        self.chunks = 0
        self.failed = False
        try:
            self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise UserError(f"{path}: cannot record ({exc.strerror})") from None
        self._next_link_check = time.monotonic() + _LINK_CHECK_S
        self._write(header.encode())

    def write(self, data: bytes, arrival_s: float) -> None:
        """One read from the link, ``arrival_s`` seconds after the capture started."""
        if self._fd is None or not data:
            return
        self._write(_CHUNK.pack(arrival_s, len(data), zlib.crc32(data)) + data)
        self.chunks += 1
        now = time.monotonic()
        if self._fd is not None and now >= self._next_link_check:
            self._next_link_check = now + _LINK_CHECK_S
            self._check_linked()

    def _write(self, block: bytes) -> None:
        fd = self._fd
        assert fd is not None, "writes stop when the file closes"
        view = memoryview(block)
        try:
            while view:
                view = view[os.write(fd, view):]
        except OSError as exc:
            self._stop(f"writing failed ({exc.strerror})")

    def _check_linked(self) -> None:
        assert self._fd is not None, "checked only while open"
        try:
            removed = os.fstat(self._fd).st_nlink == 0
        except OSError as exc:
            self._stop(f"cannot check the file ({exc.strerror})")
            return
        if removed:
            self._stop("the file or its folder was removed")

    def _stop(self, reason: str) -> None:
        log.error("recording to %s stopped after %d chunks: %s; the gateway goes on without it",
                  self.path, self.chunks, reason)
        self.failed = True
        self.close()

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.close(fd)
            except OSError as exc:
                log.error("recording to %s: closing failed (%s)", self.path, exc.strerror)


class RecordingLink:
    """A link that records what it reads: ``--record`` without a change to the live loop.

    Arrival times are taken right after each read, on the monotonic clock,
    from when recording started. Reads are gathered for ``COALESCE_S`` into
    one chunk stamped with its last read's arrival, the arrival of its newest
    frame, as the live pipeline takes a read; the chunk is written at the
    first read after that, empty or not, so a quiet link holds no bytes
    back for longer than one read timeout more. A replay then plays a
    chunk's earlier frames at most 50 ms late, well inside the jitter the
    sample clock's tracker already averages out and far below the 0.5 s at
    which it takes a gap for an outage.
    """

    def __init__(self, link: Link, recorder: CaptureWriter) -> None:
        self.link, self.recorder = link, recorder
        self.name = link.name
        self._start = time.monotonic()
        self._pending: list[bytes] = []
        self._first_arrival_s = 0.0          # of the chunk being gathered: when it is due to be written
        self._pending_arrival_s = 0.0        # of its newest read: the chunk's stamp

    @property
    def realtime(self) -> bool:
        return self.link.realtime

    @property
    def at_end(self) -> bool:
        return self.link.at_end

    @property
    def reconnects(self) -> int:
        return self.link.reconnects

    @property
    def connected(self) -> bool:
        return self.link.connected

    def fileno(self) -> int | None:
        return self.link.fileno()

    def read(self, timeout_s: float) -> bytes:
        data = self.link.read(timeout_s)
        arrival_s = time.monotonic() - self._start
        if self._pending and arrival_s - self._first_arrival_s >= COALESCE_S:
            self._flush()
        if data:
            if not self._pending:
                self._first_arrival_s = arrival_s
            self._pending_arrival_s = arrival_s
            self._pending.append(data)
        return data

    def _flush(self) -> None:
        self.recorder.write(b"".join(self._pending), self._pending_arrival_s)
        self._pending.clear()

    def close(self) -> None:
        self.link.close()
        if self._pending:
            self._flush()
        self.recorder.close()


def read_header(file: BinaryIO, path: str) -> CaptureHeader:
    """The header at the start of ``file``; UserError if it is not a whole capture header."""
    if file.read(len(MAGIC)) != MAGIC:
        raise UserError(f"{path}: not a capture file (no capture magic)")
    raw_len = file.read(_HEADER_LEN.size)
    if len(raw_len) < _HEADER_LEN.size:
        raise UserError(f"{path}: capture header cut short")
    (length,) = _HEADER_LEN.unpack(raw_len)
    if length > _MAX_HEADER_BYTES:
        raise UserError(f"{path}: capture header length {length} bytes is not plausible: file damaged")
    text = file.read(length)
    if len(text) < length:
        raise UserError(f"{path}: capture header cut short")
    try:
        fields = json.loads(text)
        if not isinstance(fields, dict):
            raise UserError(f"{path}: capture header is not a JSON object: file damaged")
        if fields.get("format_version") != FORMAT_VERSION:
            raise UserError(f"{path}: capture format version {fields.get('format_version')!r} "
                            f"is not one this gateway reads ({FORMAT_VERSION})")
        return CaptureHeader(**fields).checked(path)
    except UserError:
        raise
    except (ValueError, TypeError) as exc:
        raise UserError(f"{path}: capture header not readable ({exc})") from None


def iter_chunks(file: BinaryIO, path: str) -> Iterator[tuple[float, bytes]]:
    """``(arrival_s, payload)`` of every complete chunk after the header; a torn or damaged tail is
    warned about."""
    header_size = _CHUNK.size
    unpack, crc32 = _CHUNK.unpack, zlib.crc32
    offset = file.tell()
    latest_s = 0.0
    while True:
        head = file.read(header_size)
        if not head:
            return
        if len(head) == header_size:
            arrival_s, length, crc = unpack(head)
            # False for NaN and infinities too
            plausible = max(0.0, latest_s - _MAX_BACKWARDS_S) <= arrival_s <= latest_s + _MAX_GAP_S
            payload = file.read(length) if plausible else b""
            if plausible and len(payload) == length and crc32(payload) == crc:
                yield arrival_s, payload
                latest_s = max(latest_s, arrival_s)
                offset += header_size + length
                continue
        rest = file.seek(0, os.SEEK_END) - offset
        log.warning("%s: torn or damaged chunk at byte %d ignored with the %d bytes after it: "
                    "the recording was cut there", path, offset, rest)
        return


def record_link(link: Link, path: str, cfg: GatewayConfig) -> RecordingLink:
    """``link`` recorded to a new capture at ``path`` (``run --record``); closes ``link`` if that fails."""
    try:
        recorder = CaptureWriter(path, CaptureHeader.for_config(cfg, time.time()))
    except UserError:
        link.close()
        raise
    return RecordingLink(link, recorder)
