"""Flights as files: one way to open every recording the gateway reads or writes.

Like python-can's ``can.io``: many formats, one reader API, the format
chosen by the file's magic bytes first and its extension second.

- ``capture``: raw serial bytes with arrival times (:mod:`gateway.files.capture`), ``.imucap``
- ``raw``: serial bytes alone, as ``cat /dev/rfcomm0 > flight.bin`` leaves them
- ``txt``: the report's 8 whitespace-separated columns, volts and time (docs/recordings.md)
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
from gateway.files.tlog import iter_packets
from gateway.framing import Protocol1Decoder, RawFrame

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


def open_binary(path: str) -> BinaryIO:
    """A recording opened for reading, with the path in the error."""
    try:
        return open(path, "rb")
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None


def open_text(path: str) -> TextIO:
    """A text recording opened for reading, with the path in the error.

    Bytes that are not ASCII come through as surrogates, so the reader can name their line.
    """
    try:
        return open(path, encoding="ascii", errors="surrogateescape", newline="")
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


class RecordingFile:
    """A recording opened by its format: what its header says, and its contents as the format holds them.

    The one reader of every format: replay and export stream it (``chunks``,
    ``blocks``, ``packets``), inspect walks it, and ``read`` gives the whole
    recording as arrays (calibrate, thdn, evaluate). Each stream starts the
    file from the beginning (``--loop``); one is open at a time.
    """

    def __init__(self, path: str, vref_v: float = 3.3) -> None:
        # the board's ADC reference turns text files' volts into counts: set it once the board is known
        self.path, self.vref_v = path, vref_v
        self.format = detect_format(path)
        self.name = f"{self.format}:{path}"
        self.size_bytes = os.path.getsize(path)
        self.capture_header = read_capture_header(path) if self.format == "capture" else None
        # what the file says of itself (board, range, rate...); {} for files without a header
        self.header: dict = vars(self.capture_header).copy() if self.capture_header else {}
        self._file: BinaryIO | TextIO | None = None

    def chunks(self, chunk_bytes: int = RAW_CHUNK_BYTES) -> Iterator[tuple[float | None, bytes]]:
        """``(arrival_s, bytes)`` of a capture, ``(None, bytes)`` of a raw file, ``chunk_bytes`` at a time."""
        self.close()
        if self.format not in ("capture", "raw"):
            raise UserError(f"{self.path}: a {self.format} file holds no serial bytes")
        self._file = file = open_binary(self.path)
        if self.format == "raw":
            while chunk := file.read(chunk_bytes):
                yield None, chunk
            return
        capture.read_header(file, self.path)
        yield from capture.iter_chunks(file, self.path)

    def blocks(self) -> Iterator[text.SampleBlock]:
        """The samples of a txt or csv file, with their own times."""
        self.close()
        if self.format not in ("txt", "csv"):
            raise UserError(f"{self.path}: a {self.format} file holds no text samples")
        self._file = file = open_text(self.path)
        yield from text.read_blocks(file, self.path, self.format, self.vref_v)

    def packets(self) -> Iterator[tuple[int, bytes]]:
        """A tlog's ``(time_us, packet)``."""
        self.close()
        if self.format != "tlog":
            raise UserError(f"{self.path}: a {self.format} file holds no MAVLink packets")
        self._file = file = open_binary(self.path)
        yield from iter_packets(file, self.path)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def read(self, protocol: int = 1, rate_hz: float = 510.0, frame_variant: int | None = None) -> Recording:
        """Every sample, decoded, as arrays.

        Byte files are decoded as protocol 1 and timed by the sample clock
        (frame counters leave gaps where frames were lost); a capture's own
        header overrides ``protocol``, ``rate_hz`` and ``frame_variant``. Text
        files keep their own time column.
        """
        path = self.path
        try:
            if self.format in ("capture", "raw"):
                if self.capture_header is not None:
                    head = self.capture_header
                    protocol, rate_hz, frame_variant = head.protocol, head.rate_hz, head.frame_variant
                if protocol != 1:
                    raise UserError(f"{path}: protocol {protocol} carries calibrated values, not ADC counts")
                decoder = Protocol1Decoder(frame_variant)
                frames: list[RawFrame] = []
                for _, chunk in self.chunks():
                    frames.extend(decoder.feed(chunk))
                if not frames:
                    raise UserError(f"{path}: no protocol-1 frames found ({decoder.stats.errors} decoder errors, "
                                    f"{decoder.stats.garbage_bytes} garbage bytes)")
                clock = SampleClock(rate_hz)
                t_s = np.array([clock.stamp(f.counter)[0] for f in frames])
                counts = np.array([f.counts for f in frames], dtype=float).reshape(-1, 6)
            elif self.format in ("txt", "csv"):
                blocks = list(self.blocks())
                if not blocks:
                    raise UserError(f"{path}: no samples in the file")
                t_s = np.concatenate([b.t_s for b in blocks])
                counts = np.concatenate([b.counts for b in blocks])
            else:
                raise UserError(f"{path}: a {self.format} file holds MAVLink messages, not IMU samples")
        finally:
            self.close()
        return Recording(t_s, counts, counts * (self.vref_v / 4096), self.format, self.header)


def open_recording(path: str, vref_v: float = 3.3) -> RecordingFile:
    """The recording at ``path``, its format detected (``vref_v`` turns text files' volts into counts)."""
    return RecordingFile(path, vref_v)


__all__ = ["Recording", "RecordingFile", "FORMATS", "detect_format", "open_recording"]
