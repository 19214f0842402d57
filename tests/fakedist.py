"""Fake installed distributions for registry tests: dist-info folders on a temporary sys.path.

Tests use the fixture without a conftest::

    from fakedist import fake_site  # noqa: F401
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import pytest

from drivelab import registry


def _dist_info_name(dist_name: str, version: str) -> str:
    return f"{dist_name.replace('-', '_')}-{version}.dist-info"


def make_dist(
    root: Path,
    dist_name: str,
    version: str,
    entry_points: Mapping[str, Mapping[str, str]],
    modules: Mapping[str, str],
) -> None:
    """Write ``<root>/<dist_name>-<version>.dist-info`` plus the module files it points at.

    ``entry_points`` maps a group to ``{name: "module:attr"}``; ``modules`` maps a file path
    relative to ``root`` (``"fakeplug/__init__.py"``) to its source text.
    """
    root = Path(root)
    info = root / _dist_info_name(dist_name, version)
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: {version}\n", encoding="utf-8"
    )
    sections = []
    for group, eps in entry_points.items():
        lines = [f"[{group}]"] + [f"{name} = {value}" for name, value in eps.items()]
        sections.append("\n".join(lines) + "\n")
    (info / "entry_points.txt").write_text("\n".join(sections), encoding="utf-8")
    for rel, source in modules.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source, encoding="utf-8")


def _top_level_module(rel: str) -> str:
    first = Path(rel).parts[0]
    return first[:-3] if first.endswith(".py") else first


FakeSite = Callable[..., Path]


@pytest.fixture
def fake_site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeSite]:
    """A callable ``make(dist_name, version="1.0", entry_points=None, modules=None, site="site")``.

    Each call writes one distribution into ``tmp_path / site`` (a folder put in front of
    sys.path the first time it is used), refreshes the registry and returns that folder.
    Teardown takes the folders off sys.path, refreshes the registry again and drops every
    module the fake distributions provided from sys.modules.
    """
    sites: dict[str, Path] = {}
    top_modules: set[str] = set()

    def make(
        dist_name: str,
        version: str = "1.0",
        entry_points: Mapping[str, Mapping[str, str]] | None = None,
        modules: Mapping[str, str] | None = None,
        site: str = "site",
    ) -> Path:
        root = sites.get(site)
        if root is None:
            root = tmp_path / site
            root.mkdir(parents=True, exist_ok=True)
            monkeypatch.syspath_prepend(str(root))
            sites[site] = root
        modules = dict(modules or {})
        top_modules.update(_top_level_module(rel) for rel in modules)
        make_dist(root, dist_name, version, entry_points or {}, modules)
        registry.refresh()
        return root

    try:
        yield make
    finally:
        site_dirs = {str(p) for p in sites.values()}
        sys.path[:] = [p for p in sys.path if p not in site_dirs]
        for d in site_dirs:
            sys.path_importer_cache.pop(d, None)
        for mod in list(sys.modules):
            if mod.split(".", 1)[0] in top_modules:
                del sys.modules[mod]
        importlib.invalidate_caches()
        registry.refresh()
