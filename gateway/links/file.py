"""A file of raw serial bytes (``file:PATH``), as ``cat /dev/rfcomm0 > flight.bin`` leaves it."""

from __future__ import annotations

from gateway.links.base import LinkError

CHUNK_BYTES = 128   # ~10 frames


class FileLink:
    """Read in small pieces, so that pacing on the sample clock (``run --source file:``) is smooth."""

    reconnects = 0
    recorder = None
    connected = True
    realtime = False

    def __init__(self, path: str, chunk_bytes: int = CHUNK_BYTES) -> None:
        """``chunk_bytes`` small keeps a paced replay smooth; large makes a fast one fast."""
        self.name = f"file:{path}"
        self.chunk_bytes = chunk_bytes
        self.at_end = False
        try:
            self._file = open(path, "rb")
        except OSError as exc:
            raise LinkError(f"{path}: cannot read ({exc.strerror})") from None

    def read(self, timeout_s: float) -> bytes:
        data = self._file.read(self.chunk_bytes)
        if not data:
            self.at_end = True
        return data

    def fileno(self) -> None:
        """No descriptor: the live loop paces this source on its own clock."""
        return None

    def close(self) -> None:
        self._file.close()
