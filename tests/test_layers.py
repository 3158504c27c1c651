"""Layers point down only: ``tools/ → gateway/ → fusion/``.

Every import in the three packages (top-level or inside a function) is read
with ``ast``; an import that points up fails with the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("fusion", "gateway", "tools")   # bottom to top


def imports_of(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, module) of every import in the file, relative imports resolved."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, module] if module else base)
            found.append((node.lineno, module))
    return found


def upward_imports() -> set[tuple[str, str, int]]:
    out = set()
    for level, layer in enumerate(LAYERS):
        above = LAYERS[level + 1:]
        for path in sorted((ROOT / layer).rglob("*.py")):
            for line, module in imports_of(path):
                if module.split(".")[0] in above:
                    out.add((str(path.relative_to(ROOT)), module, line))
    return out


def test_no_layer_imports_one_above_it():
    found = upward_imports()
    unexpected = sorted(f"{path}:{line}: imports {module}" for path, module, line in found)
    assert not unexpected, "imports that point up a layer:\n" + "\n".join(unexpected)


def test_the_check_sees_an_upward_import(tmp_path):
    """The checker itself: an import inside a function counts, relative imports resolve."""
    module = tmp_path / "fusion" / "x.py"
    module.parent.mkdir()
    module.write_text("def f():\n    from gateway.cli import main\nfrom . import y\n")
    assert sorted(imports_of(module, tmp_path)) == [(2, "gateway.cli"), (3, "fusion")]
