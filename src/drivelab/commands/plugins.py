"""``python -m drivelab.plugins [--json] [--group G]``: every installed plugin, as a table.

Columns: group, name, distribution, version, first docstring line (for a scenario or a
metric: its ``summary``, e.g. ability, expert and suite membership). Reading the docstring
imports the plugin; one that fails to import is shown with its error in red and the
others are listed as usual (exit status 1 if any failed, so CI notices).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from typing import Any

from rich.console import Console
from rich.table import Table

from drivelab import registry
from drivelab.errors import PluginError


def _first_line(obj: Any) -> str:
    """A described plugin's ``summary`` (a scenario spec, a metric), else its docstring's."""
    summary = getattr(obj, "summary", None)
    if isinstance(summary, str):
        return summary
    doc = getattr(obj, "__doc__", None) or ""
    for line in doc.strip().splitlines():
        if line.strip():
            return line.strip()
    return ""


def rows(group: str | None = None) -> list[dict[str, Any]]:
    """One dict per entry point: group, name, distribution, version, doc, error (or None)."""
    out = []
    for entry in registry.entries(group):
        error = None
        if entry.group == registry.CONF:
            doc = f"config folder {entry.value}"
        else:
            try:
                doc = _first_line(entry.load())
            except PluginError as exc:
                doc, error = "", str(exc)
        out.append(
            {
                "group": entry.group,
                "name": entry.name,
                "distribution": entry.distribution,
                "version": entry.version,
                "doc": doc,
                "error": error,
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drivelab.plugins", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print a JSON list instead")
    parser.add_argument("--group", choices=registry.GROUPS, help="only this entry-point group")
    args = parser.parse_args(argv)
    table_rows = rows(args.group)
    counts = Counter((r["group"], r["name"]) for r in table_rows)
    duplicates = {key for key, n in counts.items() if n > 1}
    if args.json:
        print(json.dumps(table_rows, indent=2))
    else:
        table = Table(title="drivelab plugins")
        for col in ("group", "name", "distribution", "version", "doc"):
            table.add_column(col, overflow="fold")
        for r in table_rows:
            doc = f"[red]import failed: {r['error']}[/red]" if r["error"] else r["doc"]
            name = r["name"]
            if (r["group"], name) in duplicates:
                name = f"[red]{name} (offered twice)[/red]"
            table.add_row(r["group"], name, r["distribution"], r["version"], doc)
        console = Console(width=max(Console().width, 140))
        console.print(table)
        if not table_rows:
            console.print("No plugins installed: run `make setup` (it installs plugins/*).")
    return 1 if any(r["error"] for r in table_rows) or duplicates else 0


if __name__ == "__main__":
    sys.exit(main())
