"""``python -m bench [--repeats N] [--only data families] [--out FILE]``: hot paths.

Measured side by side in one process (shared machines are noisy: compare ratios, not
absolute numbers across runs). ``data``: synthetic window generation, the composed model's
forward and forward+backward per batch, at the smoke and small scales' sizes. ``families``:
the agent's cost per simulator step for each planner family (``FAMILIES`` and ``BUILT``:
the constant-velocity reference rows, MLP, the TEX-Drive decoders, LTF, DiffusionLTF,
BYOL-Drive, Think2Drive's SAC and Dreamer; each row is
:func:`bench.closed_loop.agent_cost`, which times the model against the simulator step in
the same run); ``--baseline REV`` adds REV's agent beside it in the same segments,
``--families`` picks rows.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def bench_scale(scale: str, repeats: int) -> dict[str, float]:
    from hydra.core.hydra_config import HydraConfig
    from hydra.utils import instantiate

    from drivelab.config import compose
    from drivelab.model import build_model

    cfg = compose(
        [f"scale={scale}", "data=synthetic", "paths.output_dir=/tmp/drivelab-bench"],
        return_hydra_config=True,
    )
    HydraConfig().set_config(cfg)
    dm = instantiate(cfg.data)
    dm.setup()
    ds = dm._datasets["train"]
    model, losses = build_model(cfg.model, dm.spec)
    batch = next(iter(dm.train_dataloader()))
    bs = batch["image"].shape[0]

    def window():
        return ds[0]

    def forward():
        with torch.no_grad():
            model(batch)

    def train_step():
        model.zero_grad()
        total, _ = losses(batch, model(batch))
        total.backward()

    out = {
        "batch_size": bs,
        "image_size": dm.spec.image_size[0],
        "window_ms": median_ms(window, repeats * 5),
        "forward_ms_per_batch": median_ms(forward, repeats),
        "train_step_ms_per_batch": median_ms(train_step, repeats),
    }
    out["data_ms_per_batch"] = out["window_ms"] * bs
    out["data_share_of_step"] = out["data_ms_per_batch"] / (
        out["data_ms_per_batch"] + out["train_step_ms_per_batch"]
    )
    return out


# planner family -> Hydra overrides (scale small, data synthetic, untrained weights); the
# constant-velocity rows are evaluation's reference row (eval.reference_planner in the
# job's model): of `python -m drivelab.evaluate agent=constant_velocity` (the default
# model) and of `make train` (TEX-Drive's)
FAMILIES: dict[str, tuple[str, ...]] = {
    "constant_velocity": ("model/planner=constant_velocity",),
    "constant_velocity_tex": ("experiment=tex_drive", "model/planner=constant_velocity"),
    "mlp": (),  # the default model: cnn / none / mlp
    "single": ("experiment=tex_table4/none_single",),  # one autoregressive decoder
    "moe": ("experiment=tex_table4/none_moe",),
    "emoe": ("experiment=tex_table4/none_emoe",),
    "tex_drive": ("experiment=tex_drive",),  # KTP + E-MoE
    "ltf": ("experiment=oxav/ltf",),  # plugin drivelab-oxav
    "diffusion_ltf": ("experiment=oxav/diffusion_ltf",),
}
#: families whose module is built outside Hydra's data=synthetic composition: name ->
#: "module:function" returning an ImitationModule (BYOL-Drive's full row, front camera)
BUILT: dict[str, str] = {
    "byol": "bench.byol:build_full",
    # RL policies (PolicyAgent, deciding every rl.action_repeat steps): Think2Drive's
    "sac": "bench.closed_loop:sac_module",
    "dreamer": "bench.closed_loop:dreamer_module",
}


def agent_families(
    steps: int,
    families: dict[str, tuple[str, ...]] = FAMILIES,
    segment: int = 50,
    built: dict[str, str] | None = None,
    baseline: str | None = None,
    threads: bool = True,
) -> dict:
    """Per family: agent CPU per simulator step / simulator step in lockstep evaluation
    (``eval.batch_envs`` envs, ``eval.plan_every``), one env, and one env planning every
    step, with the simulator step it was measured against. ``built``: more families by
    builder (:data:`BUILT`). ``baseline``: a git revision whose ModelAgent drives the same
    lockstep segments beside the working tree's (``lockstep_before_over_sim`` and the
    ratio ``lockstep_after_over_before``, :func:`bench.closed_loop.baseline_agent`).
    ``threads``: also time 1 against 2 torch threads (600 agent calls per family)."""
    import importlib

    from bench.closed_loop import agent_cost, baseline_agent

    before = baseline_agent(baseline) if baseline else None
    before_policy = baseline_agent(baseline, "PolicyAgent") if baseline else None
    jobs: dict[str, tuple[tuple[str, ...], str | None]] = {
        name: (overrides, None) for name, overrides in families.items()
    }
    jobs.update({name: ((), target) for name, target in (built or {}).items()})
    out = {}
    for name, (overrides, target) in jobs.items():
        module = None
        if target is not None:
            path, _, function = target.partition(":")
            module = getattr(importlib.import_module(path), function)()
        res = agent_cost(
            steps=steps,
            segment=segment,
            overrides=overrides,
            module=module,
            baseline=before_policy if getattr(module, "acts", False) else before,
            threads=threads,
        )
        cpu = res["cpu"]
        out[name] = {
            "overrides": list(overrides) if target is None else [target],
            "lockstep_over_sim": res["inference_over_sim"],
            "one_env_over_sim": res["inference_over_sim_one_env"],
            "plan_every_1_over_sim": (cpu.get("plan_every_1") or {}).get("inference_over_sim"),
            "steps_per_setting": res["steps_per_setting"],
            "sim_step_ms": cpu["sim_step_ms"],
        }
        if before is not None:
            out[name]["lockstep_before_over_sim"] = res["inference_over_sim_before"]
            out[name]["lockstep_after_over_before"] = res["lockstep_after_over_before"]
        print(name, json.dumps(out[name]), flush=True)
    return out


def print_scales(results: dict, repeats: int) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"drivelab bench (medians of {repeats}, {results['torch_threads']} torch threads)"
    )
    cols = [
        "batch_size",
        "image_size",
        "window_ms",
        "data_ms_per_batch",
        "forward_ms_per_batch",
        "train_step_ms_per_batch",
        "data_share_of_step",
    ]
    table.add_column("scale")
    for c in cols:
        table.add_column(c, justify="right")
    for scale, r in results["scales"].items():
        table.add_row(scale, *[f"{r[c]:.3g}" for c in cols])
    Console(width=160).print(table)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--only", nargs="+", choices=["data", "families"], default=["data", "families"]
    )
    parser.add_argument(
        "--steps", type=int, default=300, help="simulator steps per family and setting"
    )
    parser.add_argument(
        "--families",
        nargs="+",
        choices=[*FAMILIES, *BUILT],
        help="planner families to time (default: all of FAMILIES and BUILT)",
    )
    parser.add_argument(
        "--baseline",
        metavar="REV",
        help="git revision whose ModelAgent runs beside the working tree's in the same "
        "lockstep segments (before / after in one run), e.g. HEAD",
    )
    parser.add_argument(
        "--no-threads", action="store_true", help="skip the 1-vs-2 torch threads timing"
    )
    parser.add_argument("--out", type=Path, default=Path("bench/results.json"))
    args = parser.parse_args()
    from rich.console import Console
    from rich.table import Table

    results: dict = {"torch_threads": torch.get_num_threads()}
    if "families" in args.only:
        chosen = args.families or [*FAMILIES, *BUILT]
        if args.baseline:
            from bench.closed_loop import git_revision

            results["baseline"] = {"rev": args.baseline, "commit": git_revision(args.baseline)}
        results["steps"] = args.steps
        results["agent_families"] = agent_families(
            args.steps,
            {k: v for k, v in FAMILIES.items() if k in chosen},
            built={k: v for k, v in BUILT.items() if k in chosen},
            baseline=args.baseline,
            threads=not args.no_threads,
        )
        table = Table(title="agent CPU per simulator step / simulator step, per planner family")
        cols = ["lockstep_over_sim", "one_env_over_sim", "plan_every_1_over_sim", "sim_step_ms"]
        heads = ["family", "lockstep (evaluation)", "one env", "plan every step", "sim ms"]
        if args.baseline:
            cols[1:1] = ["lockstep_before_over_sim", "lockstep_after_over_before"]
            heads[2:2] = [f"lockstep at {args.baseline}", "after / before"]
        for c in heads:
            table.add_column(c, justify="right")
        for name, r in results["agent_families"].items():
            table.add_row(name, *["-" if r[k] is None else f"{r[k]:.3g}" for k in cols])
        Console(width=160).print(table)
    if "data" in args.only:
        results["scales"] = {s: bench_scale(s, args.repeats) for s in ("smoke", "small")}
        print_scales(results, args.repeats)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
