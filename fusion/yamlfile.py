"""YAML files as this project reads and writes them: errors that name the line, writes that are atomic."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

# libyaml's parser where PyYAML was built with it (PyPI's wheels are): the board and config files
# load in a tenth of the time, which every start of the gateway and its tools pays
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def parse_yaml(text: str, where: str, error: type[Exception]) -> Any:
    """``text`` parsed; a syntax error raises ``error("WHERE line N: not valid YAML (why)")``."""
    try:
        return yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark else ""
        raise error(f"{where}{line}: not valid YAML ({getattr(exc, 'problem', None) or exc})") from None


def write_atomically(path: str | Path, text: str) -> None:
    """Write, fsync, rename, fsync the folder: a crash leaves the old file or the new one, never half.

    Raises OSError; the caller says what the file was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
