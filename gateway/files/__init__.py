"""Flights as files: one way to open every recording the gateway reads or writes.

Like python-can's ``can.io``: many formats, one reader API, the format
chosen by the file's magic bytes first and its extension second.

- ``capture``: raw serial bytes with arrival times (:mod:`gateway.files.capture`), ``.imucap``
- ``raw``: serial bytes alone, as ``cat /dev/rfcomm0 > flight.bin`` leaves them
- ``txt``: the report's 8 whitespace-separated columns, volts and time (SPEC §6)
- ``csv``: the project's export (:data:`gateway.files.text.CSV_COLUMNS`)
- ``tlog``: MAVLink telemetry logs (:mod:`gateway.files.tlog`)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import BinaryIO, Iterator, TextIO

import numpy as np

from gateway.clock import SampleClock
from gateway.errors import UserError
from gateway.files import capture, text
from gateway.framing import Protocol1Decoder, RawFrame, encode_protocol1

FORMATS = ("capture", "raw", "txt", "csv", "tlog")
EXTENSIONS = {".imucap": "capture", ".bin": "raw", ".raw": "raw", ".txt": "txt", ".dat": "txt",
              ".csv": "csv", ".tlog": "tlog"}
RAW_CHUNK_BYTES = 65536
_SNIFF_BYTES = 4096
_TEXT_BYTES = frozenset(b"0123456789.+-eE \t\r\n,%#")


@dataclass
class Recording:
    """A whole recording as arrays, for calibration and analysis tools."""

    t_s: np.ndarray      # N sample times on the IMU clock, s
    counts: np.ndarray   # N×6 float ADC counts, board channel order ax ay az wx wy wz (text files: volts / (3.3/4096))
    volts: np.ndarray    # N×6
    format: str          # "capture", "raw", "txt", "csv"
    header: dict = field(default_factory=dict)  # what the file says of itself (board, range, rate...), {} for raw


def detect_format(path: str) -> str:
    """The format of the file at ``path``: its magic bytes, else its extension, else its content."""
    with open_binary(path) as file:
        head = file.read(_SNIFF_BYTES)
    if not head:
        raise UserError(f"{path}: the file is empty")
    if head.startswith(capture.MAGIC):
        return "capture"
    by_extension = EXTENSIONS.get(os.path.splitext(path)[1].lower())
    if by_extension is not None:
        return by_extension
    if head.startswith(text.CSV_HEADER_LINE.encode()):
        return "csv"
    if _TEXT_BYTES.issuperset(head):
        return "txt"
    if b"\xff" in head and b"\xfc" in head:
        return "raw"
    raise UserError(f"{path}: not a recording this gateway knows (formats: {', '.join(FORMATS)}; "
                    f"extensions: {', '.join(EXTENSIONS)})")


def write_raw(path: str, counts: np.ndarray) -> None:
    """N×6 counts as protocol-1 bytes with frame counters, as ``cat /dev/rfcomm0 > PATH`` records them."""
    with open(path, "wb") as file:
        file.write(b"".join(encode_protocol1(c, i % 256) for i, c in enumerate(counts.tolist())))


def iter_raw_chunks(path: str, chunk_bytes: int = RAW_CHUNK_BYTES) -> Iterator[bytes]:
    """The bytes of a raw file, ``chunk_bytes`` at a time."""
    with open_binary(path) as file:
        while chunk := file.read(chunk_bytes):
            yield chunk


def open_binary(path: str) -> BinaryIO:
    """A recording opened for reading, with the path in the error."""
    try:
        return open(path, "rb")
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None


def open_text(path: str) -> TextIO:
    """A text recording opened for reading, with the path in the error."""
    try:
        return open(path, encoding="ascii", newline="")
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None


def read_capture_header(path: str) -> capture.CaptureHeader:
    """The header of the capture at ``path``."""
    with open_binary(path) as file:
        return capture.read_header(file, path)


def iter_capture_chunks(path: str) -> Iterator[tuple[float, bytes]]:
    """``(arrival_s, bytes)`` of every complete chunk of a capture."""
    with open_binary(path) as file:
        capture.read_header(file, path)
        yield from capture.iter_chunks(file, path)


def _frames_to_arrays(frames: list[RawFrame], rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    clock = SampleClock(rate_hz)
    t_s = np.array([clock.stamp(f.counter)[0] for f in frames])
    counts = np.array([f.counts for f in frames], dtype=float).reshape(-1, 6)
    return t_s, counts


def read_samples(path: str, protocol: int = 1, rate_hz: float = 510.0, frame_variant: int | None = None,
                 vref_v: float = 3.3) -> Recording:
    """Every sample of a recording, decoded.

    Byte files are decoded as protocol 1 and timed by the sample clock
    (frame counters leave gaps where frames were lost); a capture's own
    header overrides ``protocol``, ``rate_hz`` and ``frame_variant``. Text
    files keep their own time column.
    """
    fmt = detect_format(path)
    header: dict = {}
    if fmt in ("capture", "raw"):
        if fmt == "capture":
            head = read_capture_header(path)
            header = vars(head).copy()
            protocol, rate_hz, frame_variant = head.protocol, head.rate_hz, head.frame_variant
            chunks: Iterator[bytes] = (data for _, data in iter_capture_chunks(path))
        else:
            chunks = iter_raw_chunks(path)
        if protocol != 1:
            raise UserError(f"{path}: protocol {protocol} carries calibrated values, not ADC counts")
        decoder = Protocol1Decoder(frame_variant)
        frames: list[RawFrame] = []
        for chunk in chunks:
            frames.extend(decoder.feed(chunk))
        if not frames:
            raise UserError(f"{path}: no protocol-1 frames found ({decoder.stats.errors} decoder errors, "
                            f"{decoder.stats.garbage_bytes} garbage bytes)")
        t_s, counts = _frames_to_arrays(frames, rate_hz)
    elif fmt in ("txt", "csv"):
        with open_text(path) as file:
            blocks = list(text.read_blocks(file, path, fmt, vref_v))
        if not blocks:
            raise UserError(f"{path}: no samples in the file")
        t_s = np.concatenate([b.t_s for b in blocks])
        counts = np.concatenate([b.counts for b in blocks])
    else:
        raise UserError(f"{path}: a {fmt} file holds MAVLink messages, not IMU samples")
    return Recording(t_s, counts, counts * (vref_v / 4096), fmt, header)


__all__ = ["Recording", "FORMATS", "detect_format", "read_samples"]
