"""Helpers for the tests of drivelab and of its plugins: run a command, read what it wrote.

A plugin's tests (``plugins/<dist>/tests``) import these instead of drivelab's own
``tests/conftest.py``, which is not part of the public API::

    from drivelab.testing import REPO, read_json, run_cli, run_report

Every command runs with wandb offline (no account, no network). :func:`offline` sets the
same for the calling process; it is also a pytest plugin (``-p drivelab.testing`` in
drivelab's pytest settings), whose :func:`pytest_configure` calls it for every session and
whose fixture ``smoke_run`` (one finished smoke training per session) every test may ask for.

The test tiers run in pytest-xdist workers (``make test``: ``pytest -n ...``):
:func:`session_dir` builds a folder once for all the workers of a session, and a test
marked ``installs`` (a real pip install into the environment the workers share) runs alone.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from drivelab.config import CONF_DIR

#: the drivelab checkout (its conf/, sweeps/, plugins/): where the tests run from
REPO = CONF_DIR.parent

#: the environment every command of a test runs with
OFFLINE = {"WANDB_MODE": "offline", "WANDB_SILENT": "true"}


def offline() -> None:
    """wandb offline and silent, Hydra's short errors, in this process (unless set)."""
    for key, value in {**OFFLINE, "HYDRA_FULL_ERROR": "0"}.items():
        os.environ.setdefault(key, value)


def pytest_configure(config: Any) -> None:
    """pytest hook: the session runs offline (drivelab's and the plugins' tests alike); the
    ``installs`` marker; in a pytest-xdist worker, :func:`one_thread_per_worker`."""
    offline()
    config.addinivalue_line("markers", f"{INSTALLS}: {_INSTALLS_DOC}")
    if os.environ.get("PYTEST_XDIST_WORKER"):
        one_thread_per_worker()


def one_thread_per_worker() -> None:
    """One torch (OpenMP) thread in this pytest-xdist worker and in the commands it starts:
    the tiers run one worker per core, so a worker's second thread only spins against the
    other workers (OpenMP's busy-wait). A test that sets its own thread count still does."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:  # imported already: its pool is sized, resize it
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


#: the marker of a test that pip-installs into this environment (and uninstalls after)
INSTALLS = "installs"
_INSTALLS_DOC = (
    "pip-installs into this environment, which every other test would see (a plugin's "
    "scenario in the default suite): under pytest-xdist it runs while no other test does"
)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: Any, nextitem: Any) -> Iterator[None]:
    """pytest hook: under pytest-xdist, a test marked ``installs`` holds the session's lock
    exclusively (setup, call and teardown), every other test shares it: the workers share
    one environment, so nothing else runs while a plugin is installed into it."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if not run:
        yield
        return
    exclusive = item.get_closest_marker(INSTALLS) is not None
    with _locked(Path(tempfile.gettempdir()) / f"drivelab-tests-{run}.lock", shared=not exclusive):
        yield


#: set (to anything but 0) to run every :func:`run_cli` command in a fresh interpreter
FRESH_ENV = "DRIVELAB_TEST_FRESH"

#: what a warm interpreter imports before it forks a command: what takes most of a
#: command's 5-9 s start-up here (torch with torch._dynamo, torchmetrics with scipy.signal,
#: Hydra, pandas, highway-env). Not Lightning, nor drivelab: Lightning gives its logger its
#: own handler or lets it propagate to Hydra's, by whether logging is set up when it is
#: first imported, which differs between the commands (drivelab.train imports it late).
WARM_PRELOAD = (
    "torch",
    "torch._dynamo",
    "torchmetrics",
    "scipy.signal",
    "hydra",
    "omegaconf",
    "pandas",
    "gymnasium",
    "highway_env",
)

#: environment variables an interpreter reads only at its start: a command that changes one
#: gets a fresh interpreter
_STARTUP_ENV = ("PYTHON", "OMP_", "MKL_", "LD_", "KMP_")


def run_cli(
    args: list[str],
    cwd: Path,
    timeout: float = 300,
    env: dict[str, str] | None = None,
    fresh: bool = False,
) -> subprocess.CompletedProcess:
    """``python <args>``, output captured, as its own process. ``python -m <module> ...``
    is forked from a warm interpreter (:func:`_warm`: imported once per test process, then
    each command in a child process of its own, from the import state of a fresh
    interpreter): the same exit status, stdout and stderr, without the start-up.
    ``fresh=True`` (or :data:`FRESH_ENV`), other argument forms, and an ``env`` that changes
    what an interpreter reads at its start (``PYTHONPATH``, thread counts) start a fresh
    interpreter: a plugin installed meanwhile (new paths, new metadata) needs one."""
    full = {**os.environ, **OFFLINE, **(env or {})}
    changed = {k for k, v in full.items() if v != os.environ.get(k)}  # full holds os.environ
    warm = (
        not fresh
        and os.environ.get(FRESH_ENV, "0") in ("", "0")
        and len(args) >= 2
        and args[0] == "-m"
        and not any(k.startswith(_STARTUP_ENV) for k in changed)
    )
    if warm:
        return _run_warm(args, Path(cwd), timeout, full)
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=full
    )


_WARM: Any = None


def _warm() -> Any:
    """The multiprocessing ``forkserver`` context of this test process: its server is a
    fresh interpreter that imports :data:`WARM_PRELOAD` once, then forks one child per
    command. The children start from that import state, not from the test's."""
    global _WARM
    if _WARM is None:
        import multiprocessing

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(WARM_PRELOAD))
        _WARM = ctx
    return _WARM


def _run_warm(
    args: list[str], cwd: Path, timeout: float, env: dict[str, str]
) -> subprocess.CompletedProcess:
    """``python -m <module> <rest>`` in a child of the warm interpreter (:func:`run_cli`)."""
    with tempfile.TemporaryDirectory(prefix="drivelab-cli-") as tmp:
        out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
        child = _warm().Process(
            target=_forked_command, args=(args[1], args[2:], str(cwd), env, str(out), str(err))
        )
        child.start()
        child.join(timeout)
        if child.is_alive():
            child.kill()
            child.join()
            raise subprocess.TimeoutExpired([sys.executable, *args], timeout)
        return subprocess.CompletedProcess(
            [sys.executable, *args],
            int(child.exitcode),
            out.read_text(errors="replace") if out.is_file() else "",
            err.read_text(errors="replace") if err.is_file() else "",
        )


def _forked_command(
    module: str, argv: list[str], cwd: str, env: dict[str, str], out: str, err: str
) -> None:
    """In the forked child: what ``python -m module argv`` does, from ``cwd`` with ``env``,
    stdout and stderr into the files ``out`` and ``err``; the exit status is the command's
    (SystemExit's code, 1 for an uncaught exception, as the interpreter gives)."""
    import atexit
    import multiprocessing
    import runpy
    import threading
    import traceback

    # the platform's default start method, as in a fresh interpreter: a forkserver child
    # inherits "forkserver", and each pool the command starts would import all over again
    multiprocessing.set_start_method(None, force=True)
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    for fd, path in ((1, out), (2, err)):
        handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(handle, fd)
        os.close(handle)
    sys.stdout = open(1, "w", closefd=False, encoding="utf-8", errors="backslashreplace")
    sys.stderr = open(2, "w", closefd=False, encoding="utf-8", errors="backslashreplace")
    sys.argv = [module, *argv]
    sys.path.insert(0, cwd)  # -m puts the working directory first
    sys.modules.pop(module, None)  # run as __main__, as -m does (and without runpy's warning)

    def command() -> None:
        runpy.run_module(module, run_name="__main__", alter_sys=True)

    try:
        code = _exit_status(command)
    except BaseException:  # noqa: BLE001 -- the interpreter's own handling of an uncaught one
        traceback.print_exc()
        code = 1
    try:  # what the interpreter does at exit: wait for its threads, then the atexit handlers
        threading._shutdown()  # type: ignore[attr-defined]
        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def cli_ok(root: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    """A drivelab command with ``paths.root_dir=root``, from ``root``; it must succeed."""
    proc = run_cli([*args, f"paths.root_dir={root}"], cwd=root, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def run_report(sweep: Path, runs: Path, root: Path) -> subprocess.CompletedProcess:
    """``python -m drivelab.report <sweep> --scale smoke --runs <runs> --out <root>/results``
    (the report step a study's make target runs), from ``root``."""
    args = ["-m", "drivelab.report", str(sweep), "--scale", "smoke", "--runs", str(runs)]
    return run_cli([*args, "--out", str(root / "results")], cwd=root)


def train(
    run_dir: Path,
    *overrides: str,
    cwd: Path | None = None,
    timeout: float = 300,
    run: Callable[..., subprocess.CompletedProcess] | None = None,
) -> subprocess.CompletedProcess:
    """``python -m drivelab.train scale=smoke data=synthetic logger=csv hydra.run.dir=...``,
    by ``run`` (:func:`run_cli`, a fresh interpreter, unless given: ``run_here``)."""
    args = [
        "-m",
        "drivelab.train",
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        f"hydra.run.dir={run_dir}",
        *overrides,
    ]
    return (run or run_cli)(args, cwd=cwd or run_dir.parent, timeout=timeout)


def read_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


@contextlib.contextmanager
def _locked(path: Path, shared: bool = False) -> Iterator[None]:
    """An exclusive (or shared) lock on ``path`` between processes (flock; none where there
    is no fcntl)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX: each worker builds its own
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def session_dir(tmp_path_factory: Any, name: str, build: Callable[[Path], None]) -> Path:
    """A folder ``build(folder)`` fills once per test session, for a session fixture whose
    product every test only reads (copy it to modify it). Under pytest-xdist the workers
    share it: the first to ask builds it under a file lock in the session's base folder, the
    others wait and reuse it (a build that failed is tried again by the next, and fails its
    tests there too). Without xdist: a ``tmp_path_factory`` folder."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        folder = tmp_path_factory.mktemp(name)
        build(folder)
        return folder
    # the workers' base folders (popen-gw0, ...) lie in the session's one
    folder = tmp_path_factory.getbasetemp().parent / f"shared-{name}"
    done = folder.with_name(folder.name + ".done")
    with _locked(folder.with_name(folder.name + ".lock")):
        if not done.is_file():
            shutil.rmtree(folder, ignore_errors=True)  # a failed build's leftovers
            folder.mkdir()
            build(folder)
            done.touch()
    return folder


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: Any) -> Path:
    """Run dir of one finished smoke training (:func:`train` with no overrides: the default
    model on synthetic data), built once per session (:func:`session_dir`): copy it to
    modify it."""

    def build(folder: Path) -> None:
        proc = train(folder / "run")
        assert proc.returncode == 0, proc.stderr[-3000:]

    return session_dir(tmp_path_factory, "smoke", build) / "run"


@contextlib.contextmanager
def _in_process(monkeypatch: Any) -> Iterator[None]:
    """What a command run in this process needs around it: :data:`OFFLINE`, no inherited
    ``DRIVELAB_ROOT``; restored after: the root logger's handlers (Hydra replaces them) and
    torch's thread count (a command may set its own, ``torch_threads``)."""
    import torch  # imported by every command already

    for key, value in OFFLINE.items():
        monkeypatch.setenv(key, value)
    monkeypatch.delenv("DRIVELAB_ROOT", raising=False)
    root = logging.getLogger()
    handlers, level, threads = root.handlers[:], root.level, torch.get_num_threads()
    try:
        yield
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
        torch.set_num_threads(threads)


def _exit_status(main: Callable[[], Any]) -> int:
    """``main()``'s exit status as ``sys.exit(main())`` would give it (a code that is not a
    number is printed to stderr and exits 1, as the interpreter does)."""
    try:
        code = main()
    except SystemExit as exc:
        code = exc.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


@contextlib.contextmanager
def cli_runner(monkeypatch: Any, capfd: Any) -> Iterator[Callable[..., tuple[int, str]]]:
    """A drivelab command's ``main()`` run in this process, for tests of the command line
    that need no fresh interpreter: ``run(main, *args)`` -> (exit status, stdout + stderr).
    ``monkeypatch`` and ``capfd`` are pytest's fixtures; around it: :func:`_in_process`."""

    def run(main: Callable[[], None], *args: str) -> tuple[int, str]:
        monkeypatch.setattr(sys, "argv", ["drivelab", *args])
        code = _exit_status(main)
        out, err = capfd.readouterr()
        return code, out + err

    with _in_process(monkeypatch):
        yield run


@pytest.fixture
def run_here(monkeypatch: Any, capfd: Any) -> Iterator[Callable[..., subprocess.CompletedProcess]]:
    """:func:`run_cli` without the fresh interpreter: ``run_here(["-m", module, *args], cwd,
    env=...)`` calls ``module.main()`` in this process, from ``cwd``, with ``sys.argv`` and
    the environment set, and returns the same ``CompletedProcess`` (exit status, stdout,
    stderr); around it: :func:`_in_process`. For a refusal (exit 2), a rerun that skips
    what is done, or a short evaluation: a fresh interpreter spends 5-9 s importing torch
    and Lightning first, this worker has them already. Keep :func:`run_cli` where the test
    is about the process itself (a kill, a lock held by another process, a first run's
    numbers). ``timeout`` is accepted and not enforced here (pytest-timeout's is)."""

    def run(
        args: list[str], cwd: Path, timeout: float | None = None, env: dict[str, str] | None = None
    ) -> subprocess.CompletedProcess:
        if len(args) < 2 or args[0] != "-m":
            raise ValueError(f"run_here runs `-m <module> ...` commands, not {args[:2]}")
        module = importlib.import_module(args[1])
        if not hasattr(module, "main"):  # a package: python -m runs its __main__
            module = importlib.import_module(f"{args[1]}.__main__")
        for key, value in (env or {}).items():
            monkeypatch.setenv(key, value)
        monkeypatch.chdir(cwd)
        monkeypatch.setattr(sys, "argv", [args[1], *args[2:]])
        capfd.readouterr()  # what the test printed before is not the command's
        code = _exit_status(module.main)
        out, err = capfd.readouterr()
        return subprocess.CompletedProcess([sys.executable, *args], code, out, err)

    with _in_process(monkeypatch):
        yield run


def episode_summary(**kw: Any) -> dict[str, Any]:
    """One closed-loop episode's summary as the evaluator records it (a clean success on
    ``overtake``), with ``kw`` replacing fields: input for metric tests."""
    base = {
        "scenario": "overtake",
        "ability": "overtaking",
        "route_completion": 1.0,
        "success": True,
        "crashed": False,
        "hit_static": False,
        "off_road_steps": 0,
        "red_light": 0,
        "speeding_steps": 0,
        "timed_out": False,
        "steps": 200,
        "reward": 10.0,
        "wall_time": 2.0,
    }
    return {**base, **kw}
