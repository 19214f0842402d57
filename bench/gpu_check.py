"""``python -m bench.gpu_check [--steps N] [--out FILE]``: TEX-Drive on an accelerator.

The timed part of ``bench/gpu_check.sh``: KTP + E-MoE (``experiment=tex_drive``) at
``scale=small`` with random weights on the default accelerator (CUDA when present, else the
CPU, which the script refuses unless ``--allow-cpu``), one torch thread for the host side:

- training: ``--steps`` optimiser steps of the ImitationModule's own loss and fused AdamW on
  synthetic window batches of the small scale's size, float32 and bf16 autocast alternated
  step by step, as windows per second (CUDA-synchronised wall time, the first 10 dropped);
- planning: the closed-loop plan step (the agent's model calls: encode the current frame,
  temporal over the K1-frame feature buffer, plan) at batch 1 and 8, median latency in ms,
  eager and ``model.compile=true`` (inductor) alternated call by call.

On a CPU (``--allow-cpu``) the same numbers say what bf16 and compile buy here
(docs/performance.md).

Writes one JSON with the device's name, torch's version and every number.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from drivelab.config import compose
from drivelab.config.checks import _spec


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _batch(spec: Any, size: int, device: torch.device) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    out = {}
    for k, v in spec.example_batch(size).items():
        if torch.is_tensor(v) and v.is_floating_point():
            v = torch.rand(v.shape, generator=gen)
        out[k] = v.to(device) if torch.is_tensor(v) else v
    return out


def _module(cfg: Any, device: torch.device, compiled: bool = False):
    from drivelab.training.imitation import ImitationModule

    node = OmegaConf.to_container(cfg.model, resolve=True)
    node["compile"] = bool(compiled)
    torch.manual_seed(0)
    module = ImitationModule(
        model=node,
        spec=asdict(_spec(cfg)),
        optimizer=OmegaConf.to_container(cfg.model.optimizer, resolve=True),
    )
    return module.to(device)


def train_rates(cfg: Any, device: torch.device, steps: int) -> dict[str, dict[str, float]]:
    """Windows per second of training steps (forward, losses, backward, clip, fused AdamW)
    in float32 and under bf16 autocast, the two alternated step by step (one machine load)."""
    sides = {"fp32": False, "bf16_autocast": True}
    modules = {k: _module(cfg, device) for k in sides}
    opts = {k: torch.optim.AdamW(m.parameters(), lr=1e-4, fused=True) for k, m in modules.items()}
    bs = int(cfg.data.batch_size)
    batch = _batch(_spec(cfg), bs, device)
    times: dict[str, list[float]] = {k: [] for k in sides}
    losses: dict[str, float] = {}
    for _ in range(steps + 10):
        for side, bf16 in sides.items():
            module = modules[side]
            _sync(device)
            t0 = time.perf_counter()
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                total = module.losses(batch, module.model(batch))
            loss = total[0] if isinstance(total, tuple) else total
            opts[side].zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
            opts[side].step()
            _sync(device)
            times[side].append(time.perf_counter() - t0)
            losses[side] = float(loss.detach())
    out = {}
    for side in sides:
        step = statistics.median(times[side][10:])
        out[side] = {"batch": bs, "step_ms": 1e3 * step, "windows_per_s": bs / step}
        out[side]["last_loss"] = losses[side]
    out["bf16_over_fp32"] = out["bf16_autocast"]["windows_per_s"] / out["fp32"]["windows_per_s"]
    return out


def plan_latency(cfg: Any, device: torch.device, batch: int, compiled: bool) -> dict[str, Any]:
    """Median ms of one plan step at ``batch`` envs (inference mode), eager and (``compiled``)
    torch.compile'd models alternated call by call; the compiled side's first call (its
    compile) reported apart."""
    spec = _spec(cfg)
    sides = ["eager", "compiled"] if compiled else ["eager"]
    models = {k: _module(cfg, device, compiled=k == "compiled").model.eval() for k in sides}
    b = _batch(spec, batch, device)
    times: dict[str, list[float]] = {k: [] for k in sides}
    first: dict[str, float] = {}
    with torch.inference_mode():
        for i in range(60):
            for side, model in models.items():
                # the agent's FIFO buffer holds the K1 history features, encoded earlier
                _, history = model.encode_window(b)
                mask = b["history_mask"][:, : history.shape[1]]
                extra = model.planner_inputs(b)
                _sync(device)
                t0 = time.perf_counter()
                current = model.encode(b["image"], b["ego"])
                model.plan(current, history, mask, b["goal"], b["ego"], extra)
                _sync(device)
                dt = time.perf_counter() - t0
                if i == 0:
                    first[side] = dt
                times[side].append(dt)
    out: dict[str, Any] = {"batch": batch}
    for side in sides:
        out[f"{side}_ms"] = 1e3 * statistics.median(times[side][10:])
        out[f"{side}_first_call_s"] = first[side]
    if compiled:
        out["eager_over_compiled"] = out["eager_ms"] / out["compiled_ms"]
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("outputs/gpu_check/gpu_check.json"))
    ap.add_argument("--allow-cpu", action="store_true", help="run on the CPU (a dry run)")
    ap.add_argument("--no-compile", action="store_true")
    args = ap.parse_args(argv)
    cuda = torch.cuda.is_available()
    if not cuda and not args.allow_cpu:
        raise SystemExit("bench.gpu_check: no CUDA device here (pass --allow-cpu for a dry run)")
    device = torch.device("cuda" if cuda else "cpu")
    torch.set_num_threads(1)
    cfg = compose(["experiment=tex_drive", "scale=small", "data=synthetic"])
    out: dict[str, Any] = {
        "device": torch.cuda.get_device_name(device) if cuda else "cpu",
        "torch": torch.__version__,
        "experiment": "tex_drive",
        "scale": "small",
        "train": train_rates(cfg, device, args.steps),
        "plan": {f"batch_{b}": plan_latency(cfg, device, b, not args.no_compile) for b in (1, 8)},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
