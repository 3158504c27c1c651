"""Text and YAML files as this project reads and writes them: errors that name the line, writes that are atomic.

Every text file the gateway and its tools read (config, board, parameters,
reference CSVs) comes through :func:`read_text`, and every YAML one through
:func:`parse_yaml`, so a file in the wrong encoding, with a key twice or
with a syntax error gives the same one-line error naming the file and line.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

# libyaml's parser where PyYAML was built with it (PyPI's wheels are): the board and config files
# load in a tenth of the time, which every start of the gateway and its tools pays
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MERGE_TAG = "tag:yaml.org,2002:merge"
_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: Any, line: int) -> None:
        super().__init__(f"key {key!r} given twice (YAML would silently keep the last)")
        self.line = line


class _UniqueKeyLoader(_SAFE_LOADER):  # type: ignore[valid-type,misc]
    """The safe loader, refusing a mapping that names a key twice (YAML would keep the last silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != _MERGE_TAG:
                key = self.construct_object(key_node)
                if key in seen:
                    raise _DuplicateKey(key, key_node.start_mark.line + 1)
                seen.add(key)
        return super().construct_mapping(node, deep)


def read_text(path: str | Path, where: str, error: type[Exception]) -> str:
    """The file at ``path`` as UTF-8 text (a leading BOM allowed); anything else raises ``error``
    naming ``where`` and the line of the first byte that is not UTF-8."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise error(f"{where}: cannot read ({exc.strerror})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        found = "UTF-16 text" if data.startswith(_UTF16_BOMS) else f"byte 0x{data[exc.start]:02x}"
        raise error(f"{where} line {line}: {found} where UTF-8 text was expected "
                    f"(save the file as UTF-8)") from None


def parse_yaml(text: str, where: str, error: type[Exception]) -> Any:
    """``text`` parsed; a syntax error or a key given twice raises ``error("WHERE line N: why")``."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except _DuplicateKey as exc:
        raise error(f"{where} line {exc.line}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark else ""
        why = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise error(f"{where}{line}: not valid YAML ({why})") from None
    except (ValueError, OverflowError, RecursionError) as exc:
        # a scalar YAML resolves but Python cannot hold (a timestamp such as 2024-13-40), or nesting too deep
        raise error(f"{where}: not valid YAML ({exc})") from None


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
