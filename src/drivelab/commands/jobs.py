"""One job map for the commands that fan work out to processes (collect, evaluate, raters):
``workers`` spawned processes (or this one), a rich progress bar, and every failure listed
at the end while the other jobs finish and keep their results; and that progress bar."""

from __future__ import annotations

import logging
import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TypeVar

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

from drivelab.errors import DrivelabError

log = logging.getLogger("drivelab.jobs")
J = TypeVar("J")
R = TypeVar("R")


def progress_bar() -> Progress:
    """drivelab's progress bar: description, bar, done / total, elapsed time."""
    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )


def map_jobs(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    *,
    workers: int,
    description: str,
    failed: str,
    name: Callable[[J], str] = str,
    size: Callable[[J], int] = lambda job: 1,
    on_result: Callable[[J, R], None] | None = None,
    error: type[DrivelabError] = DrivelabError,
) -> list[R]:
    """``fn(job)`` for every job, in ``workers`` spawned processes (1: in this one), under a
    progress bar of ``description`` advancing ``size(job)`` per job; the results (job order
    in this process, completion order across processes). ``on_result(job, result)`` runs
    here as each one arrives (collect saves its manifest there). A job that raises is
    logged and the others go on; then ``error`` lists them: "<n> <failed>: <name>: <error>"
    (the first five). ``fn`` and its bound arguments must pickle (a module-level function,
    or a ``functools.partial`` of one)."""
    results: list[R] = []
    failures: list[str] = []

    def done(job: J, get: Callable[[], R]) -> None:
        try:
            result = get()
            if on_result is not None:
                on_result(job, result)
        except Exception as exc:  # noqa: BLE001 - one bad job must not lose the others
            failures.append(f"{name(job)}: {type(exc).__name__}: {exc}")
            log.error("%s failed: %s: %s", name(job), type(exc).__name__, exc)
        else:
            results.append(result)

    with progress_bar() as progress:
        task = progress.add_task(description, total=sum(size(job) for job in jobs))
        if workers <= 1:
            for job in jobs:
                done(job, lambda job=job: fn(job))
                progress.advance(task, size(job))
        else:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(fn, job): job for job in jobs}
                for fut in as_completed(futures):
                    done(futures[fut], fut.result)
                    progress.advance(task, size(futures[fut]))
    if failures:
        raise error(f"{len(failures)} {failed}: " + "; ".join(failures[:5]))
    return results
