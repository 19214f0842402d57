"""drivelab.commands.jobs.map_jobs: every job runs, every failure is reported, the others kept."""

from __future__ import annotations

import pytest

from drivelab.commands.jobs import map_jobs
from drivelab.errors import DataError, DrivelabError


@pytest.mark.parametrize("workers", [1, 2])
def test_map_jobs_reports_every_failure_and_keeps_the_others(workers):
    kept = {}
    with pytest.raises(DrivelabError) as err:
        map_jobs(
            int,  # a builtin pickles into spawned workers
            ["1", "x", "3", "y"],
            workers=workers,
            description="parsing",
            failed="job(s) failed",
            name=lambda job: f"job {job}",
            on_result=kept.__setitem__,
        )
    message = str(err.value)
    assert message.startswith("2 job(s) failed: ")
    assert "job x: ValueError" in message and "job y: ValueError" in message
    assert kept == {"1": 1, "3": 3}  # the jobs after a failure still ran


@pytest.mark.parametrize("workers", [1, 2])
def test_map_jobs_returns_every_result(workers):
    results = map_jobs(
        abs, [-1, 2, -3], workers=workers, description="abs", failed="failed", size=lambda j: 2
    )
    assert sorted(results) == [1, 2, 3]


def test_map_jobs_raises_the_callers_error_class_and_counts_on_result_failures():
    def refuse(job, result):
        raise OSError(f"cannot save {job}")

    with pytest.raises(DataError, match="1 annotation"):
        map_jobs(
            str,
            [5],
            workers=1,
            description="d",
            failed="annotation(s) failed",
            on_result=refuse,
            error=DataError,
        )
