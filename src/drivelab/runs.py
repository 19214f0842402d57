"""Run bookkeeping: config hash, git revision, atomic JSON files in the Hydra run dir.

A run dir holds ``status.json`` (running / failed / succeeded, with the error) from the
start, and ``metrics.json`` only once the run has succeeded, written atomically, so a
killed or failed run never looks finished.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from drivelab.errors import CompositionError, DrivelabError

#: top-level keys that do not change the trained weights (where files go, how the run is
#: logged, how many processes, how it is evaluated afterwards)
NON_RESULT_KEYS = (
    "paths",
    "logger",
    "callbacks",
    "hydra",
    "task_name",
    "torch_threads",
    "resume",
    "workers",
    "eval",
    "controller",
    "agent",
    "ckpt",
    "episodes",
    "report",
)  # a sweep file's report: section is read by drivelab.commands.report only


def to_plain(value: Any) -> Any:
    """An OmegaConf node as plain containers (resolved), a numpy scalar or array as Python
    numbers or lists; anything else unchanged: what plugins, pickles and JSON files take."""
    if OmegaConf.is_config(value):
        return OmegaConf.to_container(value, resolve=True)
    if type(value).__module__ == "numpy" and hasattr(value, "tolist"):
        return value.tolist()
    return value


def is_rank_zero() -> bool:
    """Whether this process writes the run dir's files: rank 0 of a distributed run, or the
    only process. Lightning's rank (from the launcher's environment: ``RANK``, ``LOCAL_RANK``,
    ``SLURM_PROCID``; its global rank once the strategy is set up) on node 0 (``NODE_RANK``)."""
    # local (import cost): Lightning takes seconds; drivelab.runs is imported by collection
    # and evaluation workers (drivelab.data.manifest, drivelab.eval.gifs); only training asks
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    node = int(os.environ.get("NODE_RANK") or os.environ.get("GROUP_RANK") or 0)
    return int(getattr(rank_zero_only, "rank", 0) or 0) == 0 and node == 0


#: The version of :func:`config_hash`. The hash covers the resolved config's key names as
#: well as its values (without :data:`NON_RESULT_KEYS`), so renaming or moving a key in conf/
#: changes the hash of every config that holds it, and every study job whose result carries
#: the old hash runs again. That is done on purpose or not at all: a change to conf/ or to
#: this function that changes the hash of a config whose values stay the same (a rename, a
#: key moved to another node, another JSON encoding) bumps this version in the same commit,
#: with a line below saying why, and updates the pinned hashes in tests/test_config_hash.py,
#: which fail on any such change. A change of a value needs no bump: its hash changes
#: because the jobs it reaches do change. Version 1 hashes the config alone (the hashes
#: of the run dirs written before versions existed); from 2 on, the version is hashed too.
#:
#: 1. the resolved config without NON_RESULT_KEYS, canonical JSON (sorted keys)
CONFIG_HASH_VERSION = 1


def config_hash(cfg: DictConfig) -> str:
    """sha256 (12 hex) of the resolved config without the keys that do not affect results,
    at :data:`CONFIG_HASH_VERSION` (its comment says when to bump it)."""
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)
    kept: dict[str, Any] = {k: v for k, v in container.items() if k not in NON_RESULT_KEYS}
    hashed = kept if CONFIG_HASH_VERSION == 1 else {"version": CONFIG_HASH_VERSION, "config": kept}
    blob = json.dumps(hashed, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def git_revision(path: Path | None = None) -> str:
    """``git rev-parse HEAD`` of drivelab's checkout, ``+dirty`` if tracked files changed."""
    where = path or Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "-uno"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def write_atomic(path: Path, write: Any, mode: str = "w") -> None:
    """``write(fh)`` into a temp file beside ``path``, fsync, ``os.replace``: never half a
    file at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` through a temp file and ``os.replace``: never half a file."""

    def dump(fh: Any) -> None:
        json.dump(data, fh, indent=2, sort_keys=True, default=str)
        fh.write("\n")

    write_atomic(path, dump)


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None if it is missing or not valid JSON."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def error_message(exc: BaseException) -> str:
    """The error as status.json records it: a drivelab error's own paragraph, anything else
    prefixed with its type."""
    return str(exc) if isinstance(exc, DrivelabError) else f"{type(exc).__name__}: {exc}"


@dataclass
class RunStatus:
    """The ``status.json`` of one run dir (see :func:`run_status`); ``writes`` False: a
    process that is not rank zero, which records nothing."""

    path: Path
    config_hash: str | None = None
    writes: bool = True

    def write(self, status: str, **fields: Any) -> None:
        if self.writes:
            write_json_atomic(self.path, {"status": status, **fields})

    def running(self, config_hash: str | None = None, *, resume: bool = False) -> None:
        """Record the run as running. With ``resume``, a dir whose status holds another
        config's hash is refused first: resuming its checkpoints would mix two configs."""
        chash = config_hash or self.config_hash
        previous = read_json(self.path)
        if resume and previous and previous.get("config_hash") not in (None, chash):
            run_dir = self.path.parent
            raise CompositionError(
                f"{run_dir} holds a run of a different config (hash {previous['config_hash']}, "
                f"now {chash}); resuming would mix them. Pick a new hydra.run.dir, or pass "
                f"resume=false to start over there."
            )
        self.config_hash = chash
        self.write("running", config_hash=chash)

    def failed(self, exc: BaseException) -> None:
        """Record the error (no config hash: a fixed config may run again in this dir)."""
        self.write("failed", error=error_message(exc), error_type=type(exc).__name__)

    def succeeded(self) -> None:
        self.write("succeeded", config_hash=self.config_hash)


@contextmanager
def run_status(
    run_dir: Path, config_hash: str | None = None, *, writes: bool = True
) -> Iterator[RunStatus]:
    """The status.json lifecycle of a run: the body calls ``.running()`` once it starts;
    an exception leaves ``failed`` with the error and propagates; a clean exit records
    ``succeeded`` with the config hash (so a killed or failed run never looks finished)."""
    status = RunStatus(Path(run_dir) / "status.json", config_hash, writes)
    try:
        yield status
    except BaseException as exc:
        status.failed(exc)
        raise
    status.succeeded()
