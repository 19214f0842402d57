"""``python -m bench.hugepages [--rounds R] [--out FILE]``: what transparent huge pages buy.

With ``THP_MEM_ALLOC_ENABLE=1`` PyTorch puts large CPU tensors on huge pages and drivelab
keeps glibc's heap for the smaller ones (:mod:`drivelab.hugepages`; off by default). c10
reads the variable once per process, so each workload runs in child processes, one with
``THP_MEM_ALLOC_ENABLE=1`` and one with ``0`` (torch's and glibc's defaults), alternating
which goes first every round, so both see the same load. Each child builds its workload,
warms it up and prints the median seconds of its timed calls:

- ``copy_48mb``: ``clone`` of a 48 MB tensor (above glibc's 32 MB mmap ceiling: fresh pages
  from the kernel on every allocation), the primitive the others are made of;
- ``tex_train``: one TEX-Drive training step (``experiment=tex_drive``, ``small``: forward,
  the composed losses, backward) on a random batch of 64 full windows;
- ``tex_plan``: the lockstep plan step of TEX-Drive at ``eval.batch_envs`` 8 (encode, KTP,
  E-MoE), small tensors: the control;
- ``dreamer_small``: one gradient step of the Dreamer at Think2Drive's ``small`` sizes
  (:data:`bench.dreamer.SCALES`);
- ``dreamer_xs`` and ``sheeprl_xs``: one gradient step of drivelab's Dreamer and of sheeprl's
  DreamerV3 at sheeprl's XS sizes, the two sides of ``python -m bench.dreamer``;
- ``sac_update``: one SAC update at ``python -m bench.sac``'s sizes (256 x 256 layers, small
  tensors: the control).

Each child also counts its minor page faults per call (``getrusage``; sheeprl's: over its
whole timed run, warm-up included), which the machine's load does not change: how much of
the difference is the 4 KB pages' first touch.

One torch thread everywhere. The JSON holds every child's median, the per-round ratio
(off / on: > 1 means huge pages are faster) and its mean with a Student-t 95% interval over
the rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import drivelab  # noqa: F401  (before torch: glibc's heap kept where THP_MEM_ALLOC_ENABLE=1)

REPO = Path(__file__).resolve().parent.parent
#: workload -> timed calls per child (the Dreamer's XS steps take seconds each)
WORKLOADS: dict[str, int] = {
    "copy_48mb": 20,
    "tex_train": 5,
    "tex_plan": 50,
    "dreamer_small": 5,
    "dreamer_xs": 2,
    "sheeprl_xs": 2,
    "sac_update": 100,
}


def _tex_train() -> Callable[[], None]:
    import torch

    from bench.tex import build_module, random_window
    from drivelab.config import compose

    cfg = compose(["experiment=tex_drive", "scale=small"])
    module = build_module(cfg)
    batch = random_window(module.spec, int(cfg.data.batch_size), torch.Generator().manual_seed(0))

    def step() -> None:
        module.model.zero_grad()
        total, _ = module.losses(batch, module.model(batch))
        total.backward()

    return step


def _tex_plan() -> Callable[[], None]:
    import torch

    from bench.tex import build_module, random_window
    from drivelab.config import compose

    cfg = compose(["experiment=tex_drive", "scale=small"])
    module = build_module(cfg).eval()
    model = module.model
    b = random_window(module.spec, int(cfg.eval.batch_envs), torch.Generator().manual_seed(0))
    k1 = b["history_image"].shape[1]
    with torch.inference_mode():  # the buffered features of the K1 history frames
        history = model.encode(b["image"], b["ego"]).unsqueeze(1).repeat(1, k1, 1, 1)

    @torch.inference_mode()
    def step() -> None:
        current = model.encode(b["image"], b["ego"])
        model.plan(current, history, b["history_mask"], b["goal"], b["ego"])

    return step


def _dreamer(sizes: str) -> Callable[[], None]:
    from bench.dreamer import SCALES, XS, build, drivelab_steps

    if sizes == "xs":
        parts = build(XS, 12, 64, 0, 16, 64)
    else:
        s = SCALES["small"]
        parts = build(s, 12, s["bev"], 4, s["batch"], s["seq"])
    return lambda: drivelab_steps(parts, 1)


def _sheeprl_xs() -> float:
    """sheeprl times its own steps (it builds its agent inside): its median s/step."""
    from bench import MATMUL_PRECISION
    from bench.dreamer_sheeprl import sheeprl_grad_steps_per_s

    out = sheeprl_grad_steps_per_s(
        {"bev": (12, 64, 64), "vector": (10,)},
        30,
        size="XS",
        steps=WORKLOADS["sheeprl_xs"],
        warmup=1,
        threads=1,
        overrides=[f"float32_matmul_precision={MATMUL_PRECISION}"],
    )
    return float(statistics.median(out["step_s"]))


def _sac_update() -> Callable[[], None]:
    import torch

    from bench.sac import HYPER, drivelab_module, env_config
    from drivelab.rl.buffer import ReplayBuffer

    module = drivelab_module(env_config("straight", None), HYPER)
    planner = module.planner
    optimizers = dict(zip(planner.optimizer_groups(), module.configure_optimizers(), strict=True))
    fill = 4 * int(HYPER["batch_size"])
    replay = ReplayBuffer(int(HYPER["buffer_size"]), int(HYPER["batch_size"]))

    def states() -> dict[str, torch.Tensor]:
        return {k: torch.randn(fill, *module.shapes[k]) for k in module.stored_fields}

    actions = torch.rand(fill, 2) * 2 - 1
    replay.add(states(), actions, torch.randn(fill), states(), torch.zeros(fill, dtype=torch.bool))
    return lambda: planner.update(
        replay.sample(), module.features, optimizers, lambda loss: loss.backward()
    )


def _copy() -> Callable[[], None]:
    import torch

    x = torch.randn(12 * 1024 * 1024)
    return lambda: x.clone()


BUILDERS: dict[str, Callable[[], Callable[[], None]]] = {
    "copy_48mb": _copy,
    "tex_train": _tex_train,
    "tex_plan": _tex_plan,
    "dreamer_small": lambda: _dreamer("small"),
    "dreamer_xs": lambda: _dreamer("xs"),
    "sac_update": _sac_update,
}


def child(workload: str) -> dict[str, Any]:
    """In this process (its THP setting fixed at its first allocation): build, warm up and
    time ``workload``; the median seconds per call."""
    import torch

    from bench import MATMUL_PRECISION

    torch.set_num_threads(1)
    torch.set_float32_matmul_precision(MATMUL_PRECISION)
    torch.manual_seed(0)
    if workload == "sheeprl_xs":  # sheeprl times its own steps: the faults of them all
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        median = _sheeprl_xs()
        minflt = float(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
    else:
        fn = BUILDERS[workload]()
        fn()
        times, faults = [], []
        for _ in range(WORKLOADS[workload]):
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
            faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
        median = float(statistics.median(times))
        minflt = float(statistics.median(faults))
    return {
        "workload": workload,
        "thp": os.environ.get("THP_MEM_ALLOC_ENABLE"),
        "s": median,
        "page_faults": minflt,
    }


def run_child(workload: str, thp: bool) -> dict[str, Any]:
    env = {**os.environ, "THP_MEM_ALLOC_ENABLE": "1" if thp else "0"}
    cmd = [sys.executable, "-m", "bench.hugepages", "--child", workload]
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"bench.hugepages: {workload} (THP {thp}) failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare(workloads: Sequence[str], rounds: int) -> dict[str, Any]:
    from drivelab.hugepages import kernel_mode
    from drivelab.stats import mean_ci

    results: dict[str, Any] = {"kernel_thp": kernel_mode(), "rounds": rounds, "workloads": {}}
    for name in workloads:
        on: list[float] = []
        off: list[float] = []
        faults: dict[str, list[float]] = {"on": [], "off": []}
        for r in range(rounds):
            for thp in (True, False) if r % 2 == 0 else (False, True):
                got = run_child(name, thp)
                (on if thp else off).append(float(got["s"]))
                faults["on" if thp else "off"].append(float(got["page_faults"]))
            print(
                f"{name} round {r + 1}/{rounds}: huge pages {1e3 * on[-1]:.2f} ms "
                f"({faults['on'][-1]:.0f} faults), 4 KB pages {1e3 * off[-1]:.2f} ms "
                f"({faults['off'][-1]:.0f} faults)",
                flush=True,
            )
        ratios = [b / a for a, b in zip(on, off, strict=True)]
        mean, std, low, high = mean_ci(ratios)
        results["workloads"][name] = {
            "timed_calls": WORKLOADS[name],
            "on_s": on,
            "off_s": off,
            "on_median_s": statistics.median(on),
            "off_median_s": statistics.median(off),
            "page_faults_on": faults["on"],
            "page_faults_off": faults["off"],
            "ratio_rounds": ratios,
            "ratio_mean": mean,
            "ratio_ci": [low, high],
        }
    return results


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", nargs="+", choices=list(WORKLOADS), default=list(WORKLOADS))
    ap.add_argument("--child", choices=list(WORKLOADS), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=Path("bench/hugepages.json"))
    args = ap.parse_args(argv)
    if args.child:
        out = child(args.child)
        print(json.dumps(out))
        return out
    results = compare(args.only, args.rounds)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")
    for name, w in results["workloads"].items():
        low, high = w["ratio_ci"]
        f_on, f_off = (statistics.median(w[f"page_faults_{k}"]) for k in ("on", "off"))
        print(
            f"{name:14s} on {1e3 * w['on_median_s']:9.2f} ms  off {1e3 * w['off_median_s']:9.2f} ms"
            f"  off/on {w['ratio_mean']:.2f} [{low:.2f}, {high:.2f}]  page faults per call "
            f"{f_on:.0f} / {f_off:.0f}"
        )
    return results


if __name__ == "__main__":
    main()
