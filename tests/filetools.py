"""Recordings written and read back the way tests need them, in the gateway's own formats (gateway/files)."""

from __future__ import annotations

from typing import Iterator

import numpy as np

from gateway.files import open_binary
from gateway.files.tlog import iter_packets
from gateway.framing import encode_protocol1


def write_raw(path: str, counts: np.ndarray) -> None:
    """N×6 counts as protocol-1 bytes with frame counters, as ``cat /dev/rfcomm0 > PATH`` records them."""
    with open(path, "wb") as file:
        file.write(b"".join(encode_protocol1(c, i % 256) for i, c in enumerate(counts.tolist())))


def write_report_text(path: str, t_s: np.ndarray, volts: np.ndarray) -> None:
    """The report's 8 whitespace-separated columns: six channels in volts, time (s), unused."""
    rows = np.column_stack([volts, t_s, np.zeros(len(t_s))])
    np.savetxt(path, rows, fmt="%.6f")


def read_tlog(path: str) -> Iterator[tuple[int, bytes]]:
    """The packets of the tlog at ``path``."""
    with open_binary(path) as file:
        yield from iter_packets(file, path)
