"""Opening a recording for reading, with its path in the error: what every format's reader starts with."""

from __future__ import annotations

from typing import BinaryIO, TextIO

from gateway.errors import UserError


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
