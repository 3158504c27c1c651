"""docs/architecture.md's paths name real code: every ``file:Class.method`` or ``file:function`` in it exists."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "docs" / "architecture.md"
REFERENCE = re.compile(r"`([\w/]+\.py):([\w.]+)`")


def _defined(path: Path) -> set[str]:
    """Top-level functions, classes and constants, and ``Class.member`` for what each class defines."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {t.id for t in targets if isinstance(t, ast.Name)}
        if isinstance(node, ast.ClassDef):
            names |= {f"{node.name}.{item.name}" for item in node.body
                      if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef))}
    return names


def test_every_file_and_function_the_map_names_exists():
    references = REFERENCE.findall(MAP.read_text())
    assert len(references) >= 20, "the map lost its paths"
    missing = [f"{file}:{name}" for file, name in references
               if not (ROOT / file).is_file() or name not in _defined(ROOT / file)]
    assert not missing, "docs/architecture.md names code that is not there: " + ", ".join(missing)


def test_every_folder_of_the_code_has_its_paragraph():
    text = MAP.read_text()
    for folder in ("fusion", "gateway", "tools", "harness", "bench", "tests", "config", "docs"):
        assert f"**`{folder}/`**" in text, folder
