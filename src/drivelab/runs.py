"""Run bookkeeping: config hash, git revision, atomic JSON files in the Hydra run dir.

A run dir holds ``status.json`` (running / failed / succeeded, with the error) from the
start, and ``metrics.json`` only once the run has succeeded, written atomically, so a
killed or failed run never looks finished. :func:`hold_dir` gives a directory (run dir, job
folder, dataset manifest) one live owner.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout
from omegaconf import DictConfig, OmegaConf

from drivelab.errors import CompositionError, DrivelabError, RunDirInUseError

log = logging.getLogger("drivelab.runs")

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

#: (node, key, default) of keys added to conf/ after studies had run: at their default, the
#: value every earlier run had, they are left out of the hash, so adding them re-runs no
#: finished job; any other value is hashed (bf16 changes results, and so may compile)
ADDED_AT_DEFAULT: tuple[tuple[str, str, Any], ...] = (
    ("model", "compile", False),
    ("trainer", "precision", "32-true"),
)


def config_hash(cfg: DictConfig) -> str:
    """sha256 (12 hex) of the resolved config without the keys that do not affect results,
    at :data:`CONFIG_HASH_VERSION` (its comment says when to bump it)."""
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)
    kept: dict[str, Any] = {k: v for k, v in container.items() if k not in NON_RESULT_KEYS}
    for node, key, default in ADDED_AT_DEFAULT:
        sub = kept.get(node)
        if isinstance(sub, dict) and key in sub and sub[key] == default:
            kept[node] = {k: v for k, v in sub.items() if k != key}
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


# --------------------------------------------------------------------------- one owner per dir

#: the lock file of a held directory (``.drivelab-<name>.lock``) and its holder's record
#: (``.drivelab-<name>.holder.json``: pid, host, command, start time)
LOCK_PREFIX = ".drivelab-"
#: how long a requeued SLURM job waits for its own earlier process to let go (seconds)
REQUEUE_WAIT_S = 120.0
#: the locks this process holds: lock path -> (the lock, how many holds)
_HELD: dict[str, list[Any]] = {}


def lock_paths(directory: Path | str, name: str = "run") -> tuple[Path, Path]:
    """The lock file and the holder's record of ``directory``'s lock ``name``."""
    d = Path(directory)
    return d / f"{LOCK_PREFIX}{name}.lock", d / f"{LOCK_PREFIX}{name}.holder.json"


def launcher_rank() -> int:
    """This process's rank as its launcher set it (``RANK``, ``LOCAL_RANK``, ``SLURM_PROCID``,
    ``JSM_NAMESPACE_RANK``, the variables Lightning reads; 0 when none is set), without
    importing Lightning: Lightning's DDP ranks > 0 re-run the command in their rank zero's
    run dir, which rank zero owns (:func:`hold_dir`)."""
    for var in ("RANK", "LOCAL_RANK", "SLURM_PROCID", "JSM_NAMESPACE_RANK"):
        value = os.environ.get(var)
        if value not in (None, ""):
            try:
                rank = int(value)
            except ValueError:
                continue
            node = int(os.environ.get("NODE_RANK") or os.environ.get("GROUP_RANK") or 0)
            return rank if rank else node
    return 0


def _holder_now() -> dict[str, Any]:
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "command": " ".join(getattr(sys, "orig_argv", None) or [sys.executable, *sys.argv]),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "slurm_job_id": os.environ.get("SLURM_JOB_ID"),
        "slurm_procid": os.environ.get("SLURM_PROCID"),
    }


def _describe(holder: dict[str, Any] | None) -> str:
    if not holder:
        return "another process (its holder record is missing or being written)"
    slurm = f", SLURM job {holder['slurm_job_id']}" if holder.get("slurm_job_id") else ""
    return (
        f"pid {holder.get('pid')} on {holder.get('host')}{slurm}, started "
        f"{holder.get('started')}: `{' '.join(str(holder.get('command')).split())}`"
    )


def _same_slurm_job(holder: dict[str, Any] | None) -> bool:
    """The holder is this SLURM job (and task) before its requeue: it is exiting."""
    job = os.environ.get("SLURM_JOB_ID")
    return bool(
        job
        and holder
        and holder.get("slurm_job_id") == job
        and holder.get("slurm_procid") == os.environ.get("SLURM_PROCID")
    )


@contextmanager
def hold_dir(
    directory: Path | str,
    what: str = "hydra.run.dir",
    *,
    name: str = "run",
    wait: bool = False,
    fix: str = "",
) -> Iterator[None]:
    """Own ``directory`` (its lock ``name``) for the body: an OS lock (``flock`` through
    :class:`filelock.FileLock`), so the kernel releases it when the holder dies, however it
    dies (a SIGKILLed run's lock file never blocks a resume). A second process asking for
    a held lock raises :class:`~drivelab.errors.RunDirInUseError` naming the holder (from
    its record, ``.drivelab-<name>.holder.json``) before it writes anything there; with
    ``wait``, it waits for the holder instead (a pipeline's collection behind another
    collector of the same dataset). The same process may hold it again (re-entrant: the
    pipeline's training step inside its job). A requeued SLURM job whose earlier process
    still holds it waits up to :data:`REQUEUE_WAIT_S` for it to exit. Only this process's
    record is removed on release; the lock file stays (unlinking it would let two
    processes lock two different files)."""
    d = Path(directory).absolute()
    label = f"{what}={d}" if " " not in what else f"{what} {d}"  # a config key, or words
    lock_file, record = lock_paths(d, name)
    key = str(lock_file)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
        return
    d.mkdir(parents=True, exist_ok=True)
    lock = FileLock(lock_file, thread_local=False, fallback_to_soft=False, preserve_lock_file=True)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        holder = _read_holder(record)
        if wait:
            log.info("%s is held by %s: waiting for it to finish", label, _describe(holder))
            lock.acquire(timeout=-1)
        elif not _same_slurm_job(holder):
            raise RunDirInUseError(
                f"{label} is in use by {_describe(holder)}. Two commands writing into "
                f"one directory would mix their files, so this one stopped before writing "
                f"anything there. Wait for that one to finish (or stop it), or pick "
                f"another directory{f' ({fix})' if fix else ''}."
            ) from None
        else:
            try:  # our own job before its requeue, still exiting
                lock.acquire(timeout=REQUEUE_WAIT_S)
            except Timeout:
                raise RunDirInUseError(
                    f"{label} is still held by this SLURM job's earlier process "
                    f"({_describe(holder)}) after {REQUEUE_WAIT_S:.0f} s: stop it "
                    f"(scancel) and requeue again."
                ) from None
    _HELD[key] = [lock, 1]
    mine = _holder_now()
    try:
        try:
            write_json_atomic(record, mine)
        except OSError:  # the record only names the holder; the lock is what counts
            pass
        yield
    finally:
        _HELD.pop(key, None)
        if (read_json(record) or {}).get("pid") == mine["pid"]:
            record.unlink(missing_ok=True)
        lock.release()


def _read_holder(record: Path) -> dict[str, Any] | None:
    """The holder's record; a moment's retry while it is being written (missing, or still
    the record of a holder that died: the new holder has locked but not yet written)."""
    found = None
    for _ in range(20):
        found = read_json(record)
        if found is not None and _alive(found):
            return found
        time.sleep(0.05)
    return found


def _alive(holder: dict[str, Any]) -> bool:
    """Whether the recorded holder may be alive (another host's: assumed so)."""
    if holder.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(holder.get("pid") or 0), 0)
    except ProcessLookupError:
        return False
    except (OSError, ValueError):
        return True
    return True
