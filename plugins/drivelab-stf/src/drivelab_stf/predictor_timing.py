"""``python -m drivelab_stf.predictor_timing --runs DIR``: time every predictor of a sweep
again, one after the other.

The jobs of ``make stf-predictor`` time their predictor while the other jobs of the sweep
train on the other cores, which inflates and spreads the numbers. This step runs after the
sweep, in one process: each job's ``checkpoints/predictor.ckpt``
(:func:`drivelab.training.checkpoint.load_predictor`) on the job's own ``measure_scene.npz``
(batch 1, the scene its FLOPs were counted on), on one torch thread, median of ``--repeats``
forwards after ``--warmup``; written to the job's ``timing.json`` (the report's ``ms`` column).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from drivelab.errors import DrivelabError
from drivelab.runs import write_json_atomic
from drivelab_stf.predictor_train import CHECKPOINT, MEASURE_SCENE, inference_ms

TIMING = "timing.json"


def time_jobs(runs: Path, warmup: int = 50, repeats: int = 500) -> list[Path]:
    """Write ``timing.json`` in every job folder under ``runs`` that has a checkpoint and a
    measurement scene; returns those files."""
    # local (import cost): Lightning takes seconds; `--help` does not pay for it
    from drivelab.training.checkpoint import load_predictor

    jobs = sorted(p.parent.parent for p in runs.rglob(CHECKPOINT.split("/")[-1]))
    jobs = [j for j in jobs if (j / CHECKPOINT).is_file() and (j / MEASURE_SCENE).is_file()]
    if not jobs:
        raise DrivelabError(
            f"No job under {runs} has {CHECKPOINT} and {MEASURE_SCENE}: run the sweep first "
            f"(make stf-predictor)."
        )
    written = []
    for job in jobs:
        model = load_predictor(job / CHECKPOINT)
        with np.load(job / MEASURE_SCENE, allow_pickle=False) as z:
            tracks, mask = torch.from_numpy(z["tracks"]), torch.from_numpy(z["mask"])
        ms = inference_ms(model, tracks, mask, warmup, repeats)
        out = job / TIMING
        write_json_atomic(
            out,
            {
                "inference_ms": round(ms, 4),
                "threads": 1,
                "batch": 1,
                "nodes": int(mask.sum()),
                "warmup": warmup,
                "repeats": repeats,
            },
        )
        print(f"{job}: {ms:.3f} ms")
        written.append(out)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab_stf.predictor_timing", description=__doc__
    )
    parser.add_argument("--runs", type=Path, required=True, help="the sweep's run folder")
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=500)
    args = parser.parse_args(argv)
    try:
        time_jobs(args.runs, args.warmup, args.repeats)
    except DrivelabError as exc:
        print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
