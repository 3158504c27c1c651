"""Layers point down only: ``tests/ → bench/ → harness/ → tools/ → gateway/ → fusion/``, with no cycle and no
hidden arrow (harness/ is what the tests and the benchmarks share; nothing imports tests/).

Every import in the four packages (top-level or inside a function) is read with ``ast``; an import
that points up fails with the file and line. An import inside a function hides an arrow from the
module's top: one that reaches a module of its own layer (its own package's ``__init__`` included)
or one above counts as a violation unless :data:`ALLOWED_FUNCTION_IMPORTS` lists it with a reason.
A function may import a lower layer (the lazy ``fusion.plots`` of a tool) or a third-party package
(scipy, matplotlib) to keep start-up cheap.

Every module is also imported alone, with no other project module loaded before it (in a child
forked from an interpreter that has loaded the third-party packages and then forgotten the project):
an import cycle that only works when some other module happens to be imported first fails there,
naming the module and its error.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("fusion", "gateway", "tools", "harness", "bench")   # bottom to top; tests/ sits above them all

# (file, module it imports inside a function): why the import cannot sit at the module's top
ALLOWED_FUNCTION_IMPORTS: dict[tuple[str, str], str] = {
    ("gateway/commandline.py", "gateway.web.view"):
        "the web server (http.server, ssl) only with --web: 30 ms of every gateway start otherwise",
}


def imports_of(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, module) of every import in the file, relative imports resolved."""
    return [(line, module) for line, module, _ in _imports(path, root)]


def _imports(path: Path, root: Path) -> list[tuple[int, str, bool]]:
    """(line, module, inside a function) of every import in the file, relative imports resolved."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    in_function = {id(node) for fn in ast.walk(tree) if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
                   for node in ast.walk(fn) if node is not fn}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, id(node) in in_function) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, module] if module else base)
            found.append((node.lineno, module, id(node) in in_function))
    return found


def _project_files(root: Path) -> list[Path]:
    return [path for layer in LAYERS for path in sorted((root / layer).rglob("*.py"))]


def _layer(module: str) -> int | None:
    top = module.split(".")[0]
    return LAYERS.index(top) if top in LAYERS else len(LAYERS) if top == "tests" else None


def upward_imports(root: Path = ROOT) -> set[tuple[str, str, int]]:
    out = set()
    for path in _project_files(root):
        own = _layer(path.relative_to(root).parts[0])
        for line, module in imports_of(path, root):
            layer = _layer(module)
            if layer is not None and own is not None and layer > own:
                out.add((str(path.relative_to(root)), module, line))
    return out


def function_level_violations(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """(file, line, module) of each import inside a function that reaches its own layer or one above."""
    out = []
    for path in _project_files(root):
        name = path.relative_to(root).as_posix()
        own = _layer(path.relative_to(root).parts[0])
        for line, module, inside in _imports(path, root):
            layer = _layer(module)
            if inside and layer is not None and own is not None and layer >= own:
                out.append((name, line, module))
    return sorted(out)


def module_names(root: Path = ROOT) -> list[str]:
    names = []
    for path in _project_files(root):
        parts = path.relative_to(root).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


# One interpreter loads the third-party packages the project imports, by importing every project
# module, then forgets the project's modules and forks one child per module: each child starts with
# none of the project in sys.modules (as a fresh interpreter would) and imports its module alone.
# A new interpreter per module costs ~0.25 s of CPU each (24 s for the tree); this costs ~3 s.
_IMPORT_EACH_ALONE = """
import os, sys, traceback
names = sys.argv[1:]
for name in names:
    try:
        __import__(name)
    except BaseException:
        pass
project = {name.split(".")[0] for name in names}
for loaded in [m for m in sys.modules if m.split(".")[0] in project]:
    del sys.modules[loaded]
running = {}   # pid: (module, read end of its pipe)
failed = {}


def reap():
    pid, status = os.wait()
    name, read = running.pop(pid)
    with os.fdopen(read, "rb") as pipe:
        message = pipe.read().decode(errors="replace").replace("\\n", " ")
    if status:
        failed[name] = message or f"exit status {status}"


for name in names:
    if len(running) >= 2 * (os.cpu_count() or 1):
        reap()
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        try:
            __import__(name)
            os._exit(0)
        except BaseException as error:
            os.write(write, "".join(traceback.format_exception_only(error)).strip().encode()[-2000:])
            os._exit(1)
    os.close(write)
    running[pid] = name, read
while running:
    reap()
for name in names:
    if name in failed:
        print(name, failed[name], sep="\\t")
"""


def modules_failing_alone(names: list[str], root: Path = ROOT) -> dict[str, str]:
    """{module: its error} for each module whose ``import`` fails with no project module loaded before it."""
    done = subprocess.run([sys.executable, "-c", _IMPORT_EACH_ALONE, *names], cwd=root, capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(root)})
    assert done.returncode == 0, done.stderr
    return dict(line.split("\t", 1) for line in done.stdout.splitlines())


def test_no_layer_imports_one_above_it():
    found = upward_imports()
    unexpected = sorted(f"{path}:{line}: imports {module}" for path, module, line in found)
    assert not unexpected, "imports that point up a layer:\n" + "\n".join(unexpected)


def test_no_function_imports_its_own_layer_or_one_above_unless_listed():
    found = function_level_violations()
    unexpected = [f"{path}:{line}: imports {module} inside a function" for path, line, module in found
                  if (path, module) not in ALLOWED_FUNCTION_IMPORTS]
    assert not unexpected, ("imports inside functions that hide an arrow (move them to the module's top, or "
                            "list them in ALLOWED_FUNCTION_IMPORTS with a reason):\n" + "\n".join(unexpected))
    stale = sorted(set(ALLOWED_FUNCTION_IMPORTS) - {(path, module) for path, _, module in found})
    assert not stale, f"ALLOWED_FUNCTION_IMPORTS lists imports that are gone: {stale}"


@pytest.mark.slow(seconds=5)
def test_every_module_imports_alone_in_a_fresh_interpreter():
    failed = [f"{name}: {error}" for name, error in modules_failing_alone(module_names()).items()]
    assert not failed, "modules that fail to import on their own:\n" + "\n".join(failed)


def test_the_check_sees_an_upward_import(tmp_path):
    """The checker itself: an import inside a function counts, relative imports resolve."""
    module = tmp_path / "fusion" / "x.py"
    module.parent.mkdir()
    module.write_text("def f():\n    from gateway.cli import main\nfrom . import y\n")
    assert sorted(imports_of(module, tmp_path)) == [(2, "gateway.cli"), (3, "fusion")]
    (tmp_path / "bench").mkdir()
    (tmp_path / "bench" / "web.py").write_text("from tests.support import ROOT\nfrom harness.web import WebGateway\n")
    assert upward_imports(tmp_path) == {("fusion/x.py", "gateway.cli", 2), ("bench/web.py", "tests.support", 1)}


def test_the_check_sees_a_hidden_sideways_import_but_not_a_lazy_lower_or_third_party_one(tmp_path):
    (tmp_path / "gateway" / "mavlink").mkdir(parents=True)
    (tmp_path / "gateway" / "files").mkdir()
    (tmp_path / "gateway" / "mavlink" / "endpoints.py").write_text(
        "import gateway.files\n\n"
        "def open_tlog():\n    from gateway.files import tlog\n    from fusion import plots\n"
        "    import scipy\n\n"
        "class Endpoint:\n    def close(self):\n        from ..files.tlog import TlogWriter\n")
    (tmp_path / "gateway" / "files" / "__init__.py").write_text("def reader():\n    from . import text\n")
    assert function_level_violations(tmp_path) == [
        ("gateway/files/__init__.py", 2, "gateway.files"),
        ("gateway/mavlink/endpoints.py", 4, "gateway.files"),
        ("gateway/mavlink/endpoints.py", 10, "gateway.files.tlog"),
    ]


def test_the_check_names_a_module_that_fails_alone(tmp_path):
    """A two-module cycle through a name imported from a partly initialised module, as fusion had."""
    (tmp_path / "fusion").mkdir()
    (tmp_path / "fusion" / "__init__.py").write_text("")
    (tmp_path / "fusion" / "a.py").write_text("from fusion.b import B\nA = 1\n")
    (tmp_path / "fusion" / "b.py").write_text("from fusion.a import A\nB = 2\n")
    failed = modules_failing_alone(["fusion", "fusion.b", "fusion.a"], tmp_path)
    assert list(failed) == ["fusion.b", "fusion.a"]
    assert "cannot import name 'A' from partially initialized module 'fusion.a'" in failed["fusion.a"]
