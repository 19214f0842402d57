"""``python bench/gpu_deps.py --missing | --all | --closure``: requirements for the GPU check.

``--all``: every requirement of drivelab (pyproject.toml) and its plugins; ``--closure [NAME ...]``:
those and their own requirements, as installed here (``name==version``), less what the GPU
image brings (torch, Lightning and everything they need): the list ``make gpu-wheels``
builds wheels of; ``--missing``: one per line, those this interpreter cannot import or whose
installed version does not satisfy the pin (the GPU image lacks Hydra, highway-env and
gymnasium). Standard library only: it runs before anything is installed.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _dependencies(toml: str) -> list[str]:
    """``[project] dependencies`` of a pyproject.toml (a regex: tomllib is 3.11+, and the
    GPU image's Python may be older)."""
    block = re.search(r"^dependencies\s*=\s*\[(.*?)\]\s*$", toml, re.S | re.M)
    if block is None:
        return []
    body = "\n".join(line.split("#", 1)[0] for line in block.group(1).splitlines())
    return re.findall(r'"([^"]+)"', body)


def requirements() -> list[str]:
    out: list[str] = []
    for path in [ROOT / "pyproject.toml", *sorted(ROOT.glob("plugins/*/pyproject.toml"))]:
        for req in _dependencies(path.read_text()):
            name = re.split(r"[<>=!~ \[;]", req, maxsplit=1)[0]
            if not name.startswith("drivelab") and req not in out:
                out.append(req)
    return out


def _satisfied(req: str) -> bool:
    name = re.split(r"[<>=!~ \[;]", req, maxsplit=1)[0]
    try:
        have = metadata.version(name)
    except metadata.PackageNotFoundError:
        return False
    pin = re.search(r"==\s*([\w.]+)", req)  # exact pins only; ranges trust the image
    return pin is None or pin.group(1) == have


IMAGE_HAS = ("torch", "lightning")
#: not needed by the check (it logs with logger=csv): wandb's wheels alone are 21 MB
NOT_NEEDED = ("wandb",)


def _name(req: str) -> str:
    return re.split(r"[<>=!~ \[;(]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _closure(names: list[str]) -> dict[str, str]:
    """name -> installed version of ``names`` and their runtime requirements (no extras)."""
    seen: dict[str, str] = {}
    todo = list(names)
    while todo:
        name = _name(todo.pop())
        if name in seen:
            continue
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue  # a requirement for another platform or Python
        seen[name] = dist.version
        todo += [r for r in dist.requires or [] if "extra ==" not in r]
    return seen


def main() -> None:
    reqs = requirements()
    if "--closure" in sys.argv:
        # --closure [NAME ...]: also leave out NAME and what only it needs (packages the
        # image is known to have: the device tool carries 64 MiB at most)
        skip = [a for a in sys.argv[2:] if not a.startswith("-")]
        image = _closure([*IMAGE_HAS, *skip])
        wanted = _closure([r for r in reqs if _name(r) not in IMAGE_HAS + NOT_NEEDED])
        print("\n".join(f"{n}=={v}" for n, v in sorted(wanted.items()) if n not in image))
    elif "--all" in sys.argv:
        print("\n".join(reqs))
    else:
        print("\n".join(r for r in reqs if _name(r) not in NOT_NEEDED and not _satisfied(r)))


if __name__ == "__main__":
    main()
