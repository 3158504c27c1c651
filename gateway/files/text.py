"""Sample recordings as text: the report's 8-column files (docs/recordings.md) and the project's CSV.

Both are read in blocks of rows, so a replay of an hour-long export does not
hold it all in memory; :func:`read_blocks` gives each block as arrays.
"""

from __future__ import annotations

import itertools
import warnings
from typing import Iterator, NamedTuple, Sequence, TextIO

import numpy as np

from gateway.errors import UserError

CHANNELS = ("ax", "ay", "az", "wx", "wy", "wz")
# The report's layout: six channels in volts, a time stamp in s, an unused column.
TXT_COLUMNS = 8
TXT_TIME_COLUMN = 6
# The project's CSV: per sample, time, raw counts (board channel order), volts,
# calibrated body-frame SI values and the estimator's attitude (MAVLink ATTITUDE units).
CSV_COLUMNS: tuple[str, ...] = (
    ("t_s",)
    + tuple(f"{c}_counts" for c in CHANNELS)
    + tuple(f"{c}_v" for c in CHANNELS)
    + ("acc_x_ms2", "acc_y_ms2", "acc_z_ms2", "gyro_x_rads", "gyro_y_rads", "gyro_z_rads")
    + ("roll_rad", "pitch_rad", "yaw_rad", "rollspeed_rads", "pitchspeed_rads", "yawspeed_rads")
)
CSV_HEADER_LINE = ",".join(CSV_COLUMNS)
_CSV_COUNTS = slice(1, 7)
_BLOCK_ROWS = 4096


class SampleBlock(NamedTuple):
    """Consecutive rows of a sample file: times (s) and N×6 float counts, board channel order."""

    t_s: np.ndarray
    counts: np.ndarray


def _parse(lines: list[str], path: str, first_line: int, columns: int, delimiter: str | None) -> np.ndarray:
    for n, line in enumerate(lines):
        if not line.isascii():
            byte = next(ord(c) - 0xDC00 for c in line if not c.isascii())
            raise UserError(f"{path}: line {first_line + n}: byte 0x{byte:02x} where a text recording has "
                            "ASCII numbers only")
    try:
        with warnings.catch_warnings():   # a block of comments only is no data, not a warning for the user
            warnings.simplefilter("ignore", UserWarning)
            rows = np.loadtxt(lines, delimiter=delimiter, ndmin=2, comments=("#", "%"))
    except ValueError as exc:
        raise UserError(f"{path}: lines {first_line}-{first_line + len(lines) - 1}: "
                        f"expected {columns} numeric columns ({exc})") from None
    if rows.size and rows.shape[1] != columns:
        raise UserError(f"{path}: line {first_line}: {rows.shape[1]} columns, expected {columns}")
    return rows


def read_blocks(file: TextIO, path: str, fmt: str, vref_v: float = 3.3) -> Iterator[SampleBlock]:
    """Blocks of a ``txt`` or ``csv`` file; counts of a txt file are its volts / (vref/4096)."""
    line_no = 1
    if fmt == "csv":
        header = file.readline().strip()
        if header != CSV_HEADER_LINE:
            raise UserError(f"{path}: not an imu-gateway CSV export (first line should be {CSV_HEADER_LINE!r})")
        line_no = 2
    columns, delimiter = (len(CSV_COLUMNS), ",") if fmt == "csv" else (TXT_COLUMNS, None)
    counts_per_volt = 4096 / vref_v
    while True:
        lines = list(itertools.islice(file, _BLOCK_ROWS))
        if not lines:
            return
        rows = _parse(lines, path, line_no, columns, delimiter)
        line_no += len(lines)
        if not rows.size:
            continue
        if fmt == "csv":
            yield SampleBlock(rows[:, 0], rows[:, _CSV_COUNTS])
        else:
            yield SampleBlock(rows[:, TXT_TIME_COLUMN], rows[:, :6] * counts_per_volt)


def _row(values: Sequence[float]) -> str:
    return ",".join(map(repr, values))


class CsvWriter:
    """The project's CSV, one row per sample."""

    def __init__(self, file: TextIO) -> None:
        self.file = file
        file.write(CSV_HEADER_LINE + "\n")

    def write(self, t_s: float, counts: Sequence[int], volts: Sequence[float], si: Sequence[float],
              attitude: Sequence[float]) -> None:
        self.file.write(f"{t_s!r},{','.join(map(str, counts))},{_row(volts)},{_row(si)},{_row(attitude)}\n")


class TxtWriter:
    """The report's 8 columns, so its MATLAB scripts read the file: six volts, time s, 0."""

    def __init__(self, file: TextIO) -> None:
        self.file = file

    def write(self, t_s: float, counts: Sequence[int], volts: Sequence[float], si: Sequence[float],
              attitude: Sequence[float]) -> None:
        self.file.write(" ".join(f"{v:.6f}" for v in volts) + f" {t_s:.6f} 0\n")

