"""``python -m bench.gpu_check [--steps N] [--out FILE]``: TEX-Drive on an accelerator.

The timed part of ``bench/gpu_check.sh``: KTP + E-MoE (``experiment=tex_drive``) at
``scale=small`` with random weights on the default accelerator (CUDA when present, else the
CPU, which the script refuses unless ``--allow-cpu``), one torch thread for the host side:

- training: ``--steps`` optimiser steps of the ImitationModule's own loss and fused AdamW on
  synthetic window batches of the small scale's size, in float32 and under bf16 autocast,
  as windows per second (CUDA-synchronised wall time, the first 10 steps dropped);
- planning: the closed-loop plan step (:class:`drivelab.eval.agent.ModelAgent`'s model
  calls: encode the current frame, temporal over the K1-frame buffer, plan) at batch 1 and
  8, median latency in ms, eager and under ``torch.compile`` (inductor).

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
from drivelab.model import build_model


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


def train_rate(cfg: Any, device: torch.device, steps: int, bf16: bool) -> dict[str, float]:
    """Windows per second of ``steps`` training steps (forward, losses, backward, AdamW)."""
    from drivelab.training.imitation import ImitationModule

    spec = _spec(cfg)
    module = ImitationModule(
        model=OmegaConf.to_container(cfg.model, resolve=True),
        spec=asdict(spec),
        optimizer=OmegaConf.to_container(cfg.model.optimizer, resolve=True),
    ).to(device)
    opt = torch.optim.AdamW(module.parameters(), lr=1e-4, fused=True)
    bs = int(cfg.data.batch_size)
    batch = _batch(spec, bs, device)
    times = []
    for _ in range(steps + 10):
        _sync(device)
        t0 = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            total = module.losses(batch, module.model(batch))
        loss = total[0] if isinstance(total, tuple) else total
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
        opt.step()
        _sync(device)
        times.append(time.perf_counter() - t0)
    step = statistics.median(times[10:])
    return {"batch": bs, "step_ms": 1e3 * step, "windows_per_s": bs / step, "loss": float(loss)}


def plan_latency(cfg: Any, device: torch.device, batch: int, compiled: bool) -> dict[str, float]:
    """Median ms of one plan step at ``batch`` envs (inference mode)."""
    spec = _spec(cfg)
    node = OmegaConf.to_container(cfg.model, resolve=True)
    node["compile"] = bool(compiled)
    model, _ = build_model(node, spec)
    model = model.to(device).eval()
    b = _batch(spec, batch, device)
    times = []
    with torch.inference_mode():
        # the agent's FIFO buffer holds the K1 history features, encoded at earlier steps
        _, history = model.encode_window(b)
        mask = b["history_mask"][:, : history.shape[1]]
        extra = model.planner_inputs(b)
        t_first = time.perf_counter()
        for i in range(60):
            _sync(device)
            t0 = time.perf_counter()
            current = model.encode(b["image"], b["ego"])
            model.plan(current, history, mask, b["goal"], b["ego"], extra)
            _sync(device)
            times.append(time.perf_counter() - t0)
            if i == 0:
                first = time.perf_counter() - t_first
    return {"batch": batch, "ms": 1e3 * statistics.median(times[10:]), "first_call_s": first}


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
        "train": {
            "fp32": train_rate(cfg, device, args.steps, bf16=False),
            "bf16_autocast": train_rate(cfg, device, args.steps, bf16=True),
        },
        "plan": {
            f"batch_{b}_{'compiled' if c else 'eager'}": plan_latency(cfg, device, b, c)
            for b in (1, 8)
            for c in ((False,) if args.no_compile else (False, True))
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
