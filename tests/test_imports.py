"""drivelab's modules import downward only: no import cycles, and each one imports.

The import graph is read from the source with ``ast``: every ``import`` / ``from ... import``
of a drivelab module, at module level or inside a function (a deferred import is still a
dependency, and a cycle through one only waits for the call that closes it). Plugins'
packages (``plugins/*/src/*``) are checked the same way.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = [REPO / "src" / "drivelab", *sorted(REPO.glob("plugins/*/src/drivelab_*"))]


def modules(package_dir: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package at ``package_dir``."""
    root = package_dir.parent
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the modules of ``mods`` it imports (a name imported from a package counts
    as the submodule when there is one, else as the package)."""

    def known(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                targets = [
                    f"{source}.{a.name}" if f"{source}.{a.name}" in mods else source
                    for a in node.names
                ]
            for target in targets:
                found = known(target)
                if found is not None and found != mod:
                    graph[mod].add(found)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected group of modules (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(_path_within(graph, set(group)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _path_within(graph: dict[str, set[str]], group: set[str]) -> list[str]:
    """A cycle through the first module of ``group``, inside ``group`` (breadth first)."""
    start = min(group)
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v] & group):
            if w == start:
                return paths[v] + [start]
            if w not in paths:
                paths[w] = paths[v] + [w]
                queue.append(w)
    raise AssertionError(f"{sorted(group)} is not strongly connected")


@pytest.mark.parametrize("package_dir", PACKAGES, ids=lambda p: p.name)
def test_no_import_cycles(package_dir: Path) -> None:
    found = cycles(import_graph(modules(package_dir)))
    assert not found, (
        "import cycles (each module must import only modules below it; move "
        "what both sides need into a lower module):\n" + "\n".join(" -> ".join(c) for c in found)
    )


def test_cycle_finder_sees_deferred_and_relative_imports(tmp_path: Path) -> None:
    """The checker itself: a cycle closed by an import inside a function, through a relative
    import, is found; the same modules without it are not a cycle."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text("from . import c\n")
    (pkg / "sub" / "c.py").write_text("def f():\n    from ..a import f\n")
    graph = import_graph(modules(pkg))
    assert cycles(graph) == [["pkg.a", "pkg.sub.b", "pkg.sub.c", "pkg.a"]]
    (pkg / "sub" / "c.py").write_text("def f():\n    import os\n")
    assert cycles(import_graph(modules(pkg))) == []


@pytest.mark.slow
def test_every_module_imports_in_a_fresh_interpreter() -> None:
    """Each module of drivelab and of the plugins imports (in one fresh interpreter, in
    name order, so no earlier test has imported anything for it)."""
    names = [
        m for package_dir in PACKAGES for m in modules(package_dir) if not m.endswith("__main__")
    ]
    code = (
        "import importlib, sys, traceback\nfailed = []\n"
        f"for name in {names!r}:\n"
        "    try:\n        importlib.import_module(name)\n"
        "    except Exception:\n        failed.append(name + ': ' + traceback.format_exc())\n"
        "print('\\n'.join(failed)); sys.exit(1 if failed else 0)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]


def test_the_kernel_imports_no_plugin() -> None:
    """src/drivelab reaches the papers' code only through the registry: no module of the
    kernel imports a plugin package (``drivelab_*``), at module level or in a function."""
    plugin_packages = {p.name for p in PACKAGES[1:]}
    found = []
    for mod, path in modules(REPO / "src" / "drivelab").items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            found += [f"{mod}: {n}" for n in names if n.split(".")[0] in plugin_packages]
    assert plugin_packages and not found, found


def test_test_modules_have_unique_names_across_the_testpaths() -> None:
    """drivelab's and the plugins' tests are collected in one session (pyproject
    ``testpaths``) and import as top-level modules: two of the same name would shadow each
    other (pytest stops with an import mismatch), so each name is used once."""
    from collections import Counter

    import tomllib

    paths = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]
    files = [
        f for pattern in paths["ini_options"]["testpaths"] for f in REPO.glob(f"{pattern}/*.py")
    ]
    assert any("plugins" in f.parts for f in files)  # the plugins' tests are collected
    counts = Counter(f.name for f in files if f.name != "__init__.py")
    assert not [n for n, c in counts.items() if c > 1], counts.most_common(3)
    assert not any(f.name == "conftest.py" for f in files if "plugins" in f.parts), (
        "plugins' tests import drivelab.testing, not a conftest of their own"
    )
