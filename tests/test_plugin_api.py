"""Plugins use drivelab's public API only: the table of docs/plugin-api.md, read from there.

Every ``import`` / ``from ... import`` in ``plugins/*/src/**/*.py`` and the plugin template
(``docs/plugin-template/src``), at module level or deferred in a function, is read with
``ast``, and so is every attribute read off a drivelab module a file imported. A violation
is a private name or module (``_name``), a drivelab module the table does not list, a name
the table does not list for its module, or another plugin's package that the plugin does not
declare in its pyproject.toml. ``bench/`` is not scanned: it measures kernel internals on
purpose (docs/plugin-api.md).
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (requires-python >= 3.10): its backport
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "plugin-api.md"
CORE = REPO / "src" / "drivelab"
#: a row of the table: | `drivelab.x` | offers (backticked names, `*` = all public) | ...
ROW = re.compile(r"^\|\s*`(drivelab(?:\.\w+)*)`\s*\|([^|]*)\|")
EVERYTHING = "*"


@dataclass(frozen=True)
class Plugin:
    dist: str  # distribution name, e.g. drivelab-oxav
    package: str  # import name, e.g. drivelab_oxav
    root: Path  # plugins/<dist>
    dependencies: frozenset[str]  # declared distributions, normalised


def normalise(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def plugins(repo: Path = REPO) -> list[Plugin]:
    out = []
    template = repo / "docs" / "plugin-template" / "pyproject.toml"  # what third parties copy
    for project in [*sorted(repo.glob("plugins/*/pyproject.toml")), template]:
        meta = tomllib.loads(project.read_text())["project"]
        deps = {
            normalise(re.split(r"[\s<>=!~;\[(]", d, maxsplit=1)[0])
            for d in meta.get("dependencies", [])
        }
        for package in sorted(
            p for p in (project.parent / "src").iterdir() if (p / "__init__.py").is_file()
        ):
            out.append(
                Plugin(normalise(meta["name"]), package.name, project.parent, frozenset(deps))
            )
    return out


def public_api(text: str) -> dict[str, frozenset[str]]:
    """Module -> the names the table offers (with ``"*"``: every public name of the module;
    the names beside it are examples, still checked to exist)."""
    api = {}
    for line in text.splitlines():
        match = ROW.match(line.strip())
        if match:
            module, offers = match.groups()
            api[module] = frozenset(re.findall(r"`([A-Za-z_]\w*|\*)`", offers))
    return api


def module_file(module: str, core: Path = CORE) -> Path | None:
    """The source file of a drivelab module (a package's ``__init__.py``), or None."""
    base = core.parent.joinpath(*module.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def module_names(path: Path) -> tuple[set[str], list[str] | None]:
    """A module's top-level public names (definitions, assignments, re-exports from drivelab)
    and its ``__all__`` (None when it has none)."""
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    exported = None
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                if isinstance(target, ast.Name):
                    names.add(target.id)
                    if target.id == "__all__":
                        exported = list(ast.literal_eval(node.value))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("drivelab"):
            names.update(a.asname or a.name for a in node.names)
    return {n for n in names if not n.startswith("_")}, exported


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


class Scanner:
    """Checks one plugin's sources against the public API and its declared dependencies."""

    def __init__(
        self,
        api: dict[str, frozenset[str]],
        plugin_packages: dict[str, str],
        own: str = "",
        dependencies: frozenset[str] = frozenset(),
        core: Path = CORE,
    ):
        self.api, self.core = api, core
        self.plugin_packages = plugin_packages  # package -> distribution
        self.own, self.dependencies = own, dependencies

    def is_module(self, name: str) -> bool:
        return module_file(name, self.core) is not None

    def check_module(self, module: str) -> list[str]:
        private = [p for p in module.split(".") if is_private(p)]
        if private:
            return [f"{module} is a private module"]
        if module not in self.api:
            return [f"{module} is not on the public list (docs/plugin-api.md)"]
        return []

    def check_name(self, module: str, name: str) -> list[str]:
        if is_private(name):
            return [f"{module}.{name} is private"]
        offered = self.api.get(module)
        if offered is None:
            return []  # the module itself is reported
        if EVERYTHING not in offered:
            if name not in offered:
                return [f"{module}.{name} is not among the names docs/plugin-api.md lists"]
            return []
        path = module_file(module, self.core)
        public, exported = module_names(path) if path else (set(), None)
        if name not in (exported if exported is not None else public):
            return [f"{module}.{name} is not a public name of {module} (its __all__)"]
        return []

    def check_plugin(self, top: str) -> list[str]:
        dist = self.plugin_packages.get(top)
        if dist is None or top == self.own or dist in self.dependencies:
            return []
        return [f"{top} is another plugin's package ({dist}), not a declared dependency"]

    def scan(self, source: str, filename: str = "<source>") -> list[str]:
        """``"<file>:<line>: <what>"`` for every violation in ``source``."""
        tree = ast.parse(source, filename)
        found: list[tuple[int, str]] = []
        aliases: dict[str, str] = {}  # local name -> the drivelab module it is bound to
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    top = alias.name.partition(".")[0]
                    found += [(node.lineno, w) for w in self.check_plugin(top)]
                    if top != "drivelab":
                        continue
                    if alias.name != "drivelab":
                        found += [(node.lineno, w) for w in self.check_module(alias.name)]
                    aliases[alias.asname or "drivelab"] = alias.name if alias.asname else "drivelab"
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                module = node.module
                found += [(node.lineno, w) for w in self.check_plugin(module.partition(".")[0])]
                if module.partition(".")[0] != "drivelab":
                    continue
                for alias in node.names:
                    sub = f"{module}.{alias.name}"
                    if self.is_module(sub):  # from drivelab import train: the module
                        found += [(node.lineno, w) for w in self.check_module(sub)]
                        aliases[alias.asname or alias.name] = sub
                        continue
                    problems = self.check_module(module) or self.check_name(module, alias.name)
                    found += [(node.lineno, w) for w in problems]
        for node in ast.walk(tree):  # drivelab.train._x, t._x after `import ... as t`
            if isinstance(node, ast.Attribute) and is_private(node.attr):
                base = node.value
                while isinstance(base, ast.Attribute):
                    base = base.value
                if isinstance(base, ast.Name) and base.id in aliases:
                    found.append((node.lineno, f"{ast.unparse(node)} reads a private name"))
        return [f"{filename}:{line}: {what}" for line, what in sorted(set(found))]


def scanner_for(
    plugin: Plugin, api: dict[str, frozenset[str]], all_plugins: list[Plugin]
) -> Scanner:
    packages = {p.package: p.dist for p in all_plugins}
    return Scanner(api, packages, plugin.package, plugin.dependencies)


API = public_api(DOC.read_text())
PLUGINS = plugins()


def test_the_table_lists_modules_and_names_that_exist() -> None:
    assert len(API) >= 10, f"docs/plugin-api.md's table parsed to {sorted(API)}"
    missing = []
    for module, names in API.items():
        path = module_file(module)
        if path is None:
            missing.append(f"{module}: no such module")
            continue
        public, exported = module_names(path)
        for name in names - {EVERYTHING}:
            if name not in public and name not in (exported or []):
                missing.append(f"{module}.{name}: not defined there")
    assert not missing, "docs/plugin-api.md lists what does not exist:\n" + "\n".join(missing)


def test_every_plugin_uses_the_public_api_only() -> None:
    assert len(PLUGINS) >= 6, [p.dist for p in PLUGINS]
    found = []
    for plugin in PLUGINS:
        scanner = scanner_for(plugin, API, PLUGINS)
        for path in sorted((plugin.root / "src").rglob("*.py")):
            found += scanner.scan(path.read_text(), path.relative_to(REPO).as_posix())
    assert not found, (
        "plugins import what docs/plugin-api.md does not offer (give it a public home in the "
        "kernel and a row there):\n" + "\n".join(found)
    )


def test_oxav_needs_nothing_from_tex() -> None:
    oxav = next(p for p in PLUGINS if p.dist == "drivelab-oxav")
    assert "drivelab-tex" not in oxav.dependencies
    for path in (oxav.root / "src").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            assert not [n for n in names if n.partition(".")[0] == "drivelab_tex"], path


def synthetic() -> Scanner:
    api = public_api(
        "| `drivelab.contracts` | `*` | stable |\n"
        "| `drivelab.train` | `quiet_lightning` | moving |\n"
        "| `drivelab.data` | `*` | stable |\n"
    )
    packages = {"drivelab_tex": "drivelab-tex", "drivelab_oxav": "drivelab-oxav"}
    return Scanner(api, packages, "drivelab_oxav", frozenset({"drivelab"}))


@pytest.mark.parametrize(
    ("source", "what"),
    [
        (
            "from drivelab.train import _quiet_lightning",
            "drivelab.train._quiet_lightning is private",
        ),
        (
            "def f():\n    from drivelab.pipeline import study_coordinates",
            "drivelab.pipeline is not on",
        ),
        ("import drivelab.sim.suite", "drivelab.sim.suite is not on"),
        ("from drivelab import pipeline", "drivelab.pipeline is not on"),
        ("from drivelab.train import main", "drivelab.train.main is not among"),
        ("from drivelab.contracts import KIND_TO_BASE", "not a public name of drivelab.contracts"),
        ("import drivelab.train as t\nt._quiet_lightning()", "t._quiet_lightning reads a private"),
        ("import drivelab\ndrivelab.train._quiet_lightning()", "reads a private name"),
        ("from drivelab_tex.encoder import BasicBlock", "another plugin's package (drivelab-tex)"),
        ("import drivelab_tex", "another plugin's package"),
    ],
)
def test_the_scanner_finds_a_violation(source: str, what: str) -> None:
    found = synthetic().scan(source, "x.py")
    assert len(found) == 1 and what in found[0], found
    assert found[0].startswith("x.py:")


def test_the_scanner_passes_the_public_api() -> None:
    source = (
        "from drivelab.contracts import Encoder, Planner\n"
        "from drivelab.data import DrivingDataModule\n"
        "from drivelab import contracts\n"
        "import drivelab.train as t\n"
        "from . import sibling\n"
        "from drivelab_oxav.heads import SourceHeads\n"
        "import torch\n"
        "def f():\n"
        "    from drivelab.train import quiet_lightning\n"
        "    return t.quiet_lightning, contracts.__name__\n"
    )
    assert synthetic().scan(source, "ok.py") == []
