"""``python -m bench.lightning_overhead``: Lightning's training step against a plain PyTorch loop.

The same ImitationModule (the default model at ``--scale``, ``data=synthetic``, the same
initial weights), the same pre-built batches through the same ``DataLoader``, the module's own
optimizer (``configure_optimizers``: fused AdamW, cosine schedule) and the trainer config's
gradient clipping, in one process. The plain loop is what a user would write by hand:
forward, losses, the finite-loss check, ``zero_grad``, backward, ``clip_grad_norm_``,
``step``. Lightning runs ``Trainer.fit`` with conf/trainer/default.yaml in several variants:

- ``defaults``: the trainer config, the callbacks of conf/callbacks/default.yaml (progress
  bar, checkpoints, LR monitor) and the CSV logger (wandb, the other default logger, is left
  out: it starts a service process and writes only every ``log_every_n_steps``);
- ``progress_100_per_s``: the defaults with Lightning's own ``RichProgressBar`` as Lightning
  configures it: updated at every batch, redrawn up to 100 times a second (the config's
  :class:`drivelab.training.progress.RichProgressBar` updates at most 4 times a second);
- ``no_progress_bar``: the defaults without the progress bar;
- ``log_every_50``: the defaults with ``trainer.log_every_n_steps=50``;
- ``log_every_step``: the defaults with ``trainer.log_every_n_steps=1`` (every sample, every
  step: what per-step ``self.log`` calls cost);
- ``bare``: no progress bar, callbacks or logger (``self.log`` still runs);
- ``bare_no_log``: ``bare`` with the module's ``self.log`` a no-op (what logging costs).

Each round runs every path for ``--steps`` steps, the order reversed every round, so the
paths share the machine's load. A step is the time between two successive step starts
(fetch, hooks, logging, progress bar and the step itself), the first ``--warmup`` of each
round dropped (and the last, which has no next start); medians of process CPU time (all
threads: the progress bar's refresh thread counts) and wall time. The ratios are medians
over Lightning's steps / the plain loop's. A last, untimed pass with Lightning's
``SimpleProfiler`` says where the per-step time goes.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import statistics
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import torch

VARIANTS = (
    "defaults",
    "progress_100_per_s",
    "no_progress_bar",
    "log_every_50",
    "log_every_step",
    "bare",
    "bare_no_log",
)


def _clocks() -> tuple[float, float]:
    """(CPU, wall) seconds: the process's CPU time leaves out waiting for a core."""
    return time.process_time(), time.perf_counter()


class _StepClock(L.Callback):
    """Records the clocks at every training step's start."""

    def __init__(self) -> None:
        self.starts: list[tuple[float, float]] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.starts.append(_clocks())


def _intervals(starts: list[tuple[float, float]], warmup: int) -> tuple[list, list]:
    cpu = [b[0] - a[0] for a, b in zip(starts, starts[1:], strict=False)][warmup:]
    wall = [b[1] - a[1] for a, b in zip(starts, starts[1:], strict=False)][warmup:]
    return cpu, wall


def _setup(scale: str, steps: int, root: str):
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from drivelab.config import compose
    from drivelab.training.imitation import ImitationModule

    cfg = compose(
        [f"scale={scale}", "data=synthetic", f"paths.root_dir={root}", f"paths.output_dir={root}"],
        return_hydra_config=True,
    )
    HydraConfig().set_config(cfg)
    from hydra.utils import instantiate

    dm = instantiate(cfg.data)
    dm.setup()
    batches = []
    for batch in dm.train_dataloader():
        batches.append(batch)
        if len(batches) == steps + 1:
            break
    while len(batches) < steps + 1:  # a small split: cycle its batches
        batches.append(batches[len(batches) % max(1, len(batches))])
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    torch.manual_seed(0)
    module = ImitationModule.from_config(
        model_cfg, dm.spec, optimizer=model_cfg.get("optimizer", {})
    )
    return cfg, batches, module


def _loader(batches: list[dict[str, torch.Tensor]]):
    """The pre-built batches, as-is (``batch_size=None``), in the main process."""
    return torch.utils.data.DataLoader(batches, batch_size=None, shuffle=False, num_workers=0)


def _plain_round(module, batches, steps: int, clip: float | None, warmup: int):
    """One round of the hand-written loop; the module's optimizer with the same cosine
    schedule over ``steps`` (``configure_optimizers`` with ``schedule=constant`` needs no
    Trainer; the scheduler is the one it would build)."""
    saved = module.optimizer_cfg
    module.optimizer_cfg = {**saved, "schedule": "constant"}
    opt = module.configure_optimizers()
    module.optimizer_cfg = saved
    schedule = saved.get("schedule", "cosine")
    sched = (
        torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1))
        if schedule not in (None, "none", "constant")
        else None
    )
    model, losses = module.model, module.losses
    module.train()
    starts = []
    for i, batch in enumerate(_loader(batches)):
        if i == steps:
            break
        starts.append(_clocks())
        with torch.enable_grad():
            total, _ = losses(batch, model(batch))
            if not bool(torch.isfinite(total.detach())):
                raise FloatingPointError(f"non-finite loss at step {i}")
            opt.zero_grad(set_to_none=True)
            total.backward()
            if clip:
                torch.nn.utils.clip_grad_norm_(module.parameters(), clip)
            opt.step()
            if sched is not None:
                sched.step()
    return _intervals(starts, warmup)


def _trainer(cfg, variant: str, steps: int, root: Path, extra: list, profiler=None):
    from hydra.utils import instantiate

    callbacks: list = list(extra)
    loggers: list = []
    kwargs: dict[str, Any] = {}
    if variant in (
        "defaults",
        "progress_100_per_s",
        "no_progress_bar",
        "log_every_50",
        "log_every_step",
    ):
        for name, node in (cfg.get("callbacks") or {}).items():
            if name == "progress" and variant == "no_progress_bar":
                continue
            if name == "progress" and variant == "progress_100_per_s":
                from lightning.pytorch.callbacks import RichProgressBar

                callbacks.append(RichProgressBar())  # Lightning's: refresh_rate 100
                continue
            callbacks.append(instantiate(node))
        loggers.append(instantiate(cfg.logger.csv, save_dir=str(root)))
    if variant in ("no_progress_bar", "bare", "bare_no_log"):
        kwargs["enable_progress_bar"] = False
    if variant.startswith("log_every_"):
        kwargs["log_every_n_steps"] = 1 if variant == "log_every_step" else 50
    return instantiate(
        cfg.trainer,
        accelerator="cpu",
        max_steps=steps,
        max_epochs=1,  # the loader holds steps + 1 batches: max_steps ends the round
        limit_val_batches=0,
        callbacks=callbacks,
        logger=loggers or False,
        default_root_dir=str(root),
        enable_checkpointing=any(type(c).__name__ == "ModelCheckpoint" for c in callbacks),
        profiler=profiler,
        **kwargs,
    )


def _lightning_round(cfg, variant, module, batches, steps, warmup, root: Path):
    clock = _StepClock()
    if variant == "bare_no_log":  # this variant's own copy of the module
        module.log = lambda *args, **kwargs: None
    trainer = _trainer(cfg, variant, steps, root, [clock])
    trainer.fit(module, train_dataloaders=_loader(batches))
    return _intervals(clock.starts, warmup)


def _profile(cfg, module, batches, steps: int, root: Path, top: int = 12) -> dict[str, float]:
    """ms per step of each per-step action of the ``defaults`` variant (SimpleProfiler)."""
    from lightning.pytorch.profilers import SimpleProfiler

    profiler = SimpleProfiler(dirpath=str(root), filename="profile")
    trainer = _trainer(cfg, "defaults", steps, root, [], profiler=profiler)
    trainer.fit(module, train_dataloaders=_loader(batches))
    per_step = {
        action: 1e3 * sum(d) / steps
        for action, d in profiler.recorded_durations.items()
        if len(d) >= steps and action not in ("run_training_epoch",)
    }
    ranked = sorted(per_step.items(), key=lambda kv: -kv[1])[:top]
    return dict(ranked)


def _median_ms(values: list[float]) -> float:
    return 1e3 * statistics.median(values)


def run(
    scale: str = "small",
    steps: int = 30,
    repeats: int = 5,
    warmup: int = 2,
    threads: int = 1,
    variants: tuple[str, ...] = VARIANTS,
    profile: bool = True,
) -> dict[str, Any]:
    """Interleaved rounds of the plain loop and each Lightning variant; see the module doc."""
    from drivelab.commands.train import quiet_lightning

    if warmup >= steps - 1:
        raise ValueError(f"--warmup {warmup} leaves no timed step of --steps {steps}")
    quiet_lightning()
    # the bench runs without validation and with short rounds: Lightning's hints about
    # those (unmonitored val/loss, log interval, loader workers) say nothing here
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    lightning_log = logging.getLogger("lightning.pytorch")
    level = lightning_log.level
    lightning_log.setLevel(logging.WARNING)  # not the per-fit "GPU available" lines
    try:
        with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore",
                message=r".*(monitored key|logging interval|num_workers|not empty|val_dataloader)",
            )
            cfg, batches, initial = _setup(scale, steps, tmp)
            if cfg.trainer.get("deterministic") in (True, "warn"):  # what the Trainer sets
                torch.use_deterministic_algorithms(True, warn_only=True)
            clip = cfg.trainer.get("gradient_clip_val")
            paths = ("plain", *variants)
            modules = {p: copy.deepcopy(initial) for p in paths}
            times: dict[str, dict[str, list[float]]] = {p: {"cpu": [], "wall": []} for p in paths}
            rounds: dict[str, list[float]] = {p: [] for p in variants}
            for r in range(repeats):
                this_round: dict[str, float] = {}
                for path in paths if r % 2 == 0 else paths[::-1]:
                    if path == "plain":
                        cpu, wall = _plain_round(modules[path], batches, steps, clip, warmup)
                    else:
                        root = Path(tmp) / f"{path}-{r}"
                        cpu, wall = _lightning_round(
                            cfg, path, modules[path], batches, steps, warmup, root
                        )
                    times[path]["cpu"] += cpu
                    times[path]["wall"] += wall
                    this_round[path] = statistics.median(cpu)
                for v in variants:
                    rounds[v].append(this_round[v] / this_round["plain"])
            prof = (
                _profile(cfg, modules["defaults"], batches, steps, Path(tmp) / "p")
                if profile
                else {}
            )
            batch_size = int(batches[0]["waypoints"].shape[0])
    finally:
        torch.set_num_threads(torch_threads)
        lightning_log.setLevel(level)
    plain = {c: _median_ms(times["plain"][c]) for c in ("cpu", "wall")}
    out: dict[str, Any] = {
        "scale": scale,
        "batch_size": batch_size,
        "steps_per_round": steps,
        "rounds": repeats,
        "warmup_steps": warmup,
        "torch_threads": threads,
        "timed_steps_per_path": len(times["plain"]["cpu"]),
        "plain": {"cpu_ms": plain["cpu"], "wall_ms": plain["wall"]},
        "lightning": {},
    }
    for v in variants:
        cpu, wall = _median_ms(times[v]["cpu"]), _median_ms(times[v]["wall"])
        out["lightning"][v] = {
            "cpu_ms": cpu,
            "wall_ms": wall,
            "ratio_cpu": cpu / plain["cpu"],
            "ratio_wall": wall / plain["wall"],
            "round_ratios_cpu": rounds[v],
        }
    if variants:
        out["ratio"] = out["lightning"][variants[0]]["ratio_cpu"]
    if profile:
        out["profile_ms_per_step"] = prof
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m bench.lightning_overhead",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scale", default="small")
    parser.add_argument("--steps", type=int, default=30, help="steps per path and round")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per round")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--no-profile", action="store_true", help="skip the profiler pass")
    parser.add_argument("--out", type=Path, default=Path("bench/lightning_overhead.json"))
    args = parser.parse_args(argv)
    res = run(
        args.scale,
        args.steps,
        args.repeats,
        args.warmup,
        args.threads,
        tuple(args.variants),
        not args.no_profile,
    )
    print(
        f"\ntraining step, scale {res['scale']} (batch {res['batch_size']}), medians of "
        f"{res['timed_steps_per_path']} steps per path, {res['torch_threads']} torch thread(s)"
    )
    print(
        f"  {'plain PyTorch':18s} cpu {res['plain']['cpu_ms']:7.2f} ms  "
        f"wall {res['plain']['wall_ms']:7.2f} ms"
    )
    for v, r in res["lightning"].items():
        print(
            f"  {'lightning ' + v:18s} cpu {r['cpu_ms']:7.2f} ms  wall {r['wall_ms']:7.2f} ms  "
            f"ratio cpu {r['ratio_cpu']:.3f}  wall {r['ratio_wall']:.3f}"
        )
    if res.get("profile_ms_per_step"):
        print(
            "\nwhere a `defaults` step goes (SimpleProfiler, ms per step, nested actions overlap)"
        )
        for action, ms in res["profile_ms_per_step"].items():
            print(f"  {ms:8.3f}  {action}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"written {args.out}")
    return res


if __name__ == "__main__":
    main()
