"""Window batches against chunk batches, side by side on one model (``python -m bench.tex
--only batching``; drivelab.data.chunks).

Each batching runs in its own worker process (1 torch thread, DataLoader workers 0, as the
studies' jobs run) that builds the same model (KTP + E-MoE at ``scale=small`` by default, the
same initial weights), its real DataModule on the on-disk expert data, and AdamW. Each worker
first reads one epoch of data (no model), so the shards are open as they are after the first
epoch of a run. The main process then alternates the workers one training step at a time
(the loader's ``next()``, forward, the model's losses, backward, optimiser step), so both see
the same machine load. Per path: training windows per second (windows in the step over its
thread CPU time, median over steps; wall beside it), frames encoded per trained window, peak
memory (the worker's peak RSS above its RSS before the first step) and where the time goes
in ms per trained window (the loader, the encoder, temporal module and planner forwards,
backward, optimiser step, the rest).
Lightning's own per-step overhead (logging, progress bar) is not in these numbers.

The data: ``--data DIR`` (default ``data/expert-small``). Without a dataset there, a TEST
dataset is written to a temporary folder (random frames, the suite's episode lengths, the
default collection noise's perturbed steps, so frames per window is representative).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from unittest import mock

#: the paths compared: name -> data overrides (batch sizes in windows). windows: the first
#: reproduction's path (32 windows, each with its K1 + 1 frames); chunks: the default at
#: scale small (64 windows); chunks_256: a larger batch (fewer steps per window, faster)
DEFAULT_PATHS: dict[str, list[str]] = {
    "windows": ["data.batching=windows", "data.batch_size=32"],
    "chunks": ["data.batching=chunks", "data.batch_size=64"],
    "chunks_256": ["data.batching=chunks", "data.batch_size=256"],
}


#: window and chunk paths with huge pages (``THP_MEM_ALLOC_ENABLE=1``: torch's, plus the
#: glibc heap drivelab keeps beside them, drivelab.hugepages) and with the allocators'
#: defaults (``_4k``), alternated in one run: ``python -m bench.tex --only batching
#: --hugepages``
HUGEPAGE_PATHS: dict[str, list[str]] = {
    f"{name}{suffix}": DEFAULT_PATHS[name]
    for name in ("windows", "chunks")
    for suffix in ("", "_4k")
}
HUGEPAGE_ENVS: dict[str, dict[str, str]] = {
    name: {"THP_MEM_ALLOC_ENABLE": "0" if name.endswith("_4k") else "1"} for name in HUGEPAGE_PATHS
}


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


class _Timer:
    """Thread CPU seconds spent inside a module's forward (forward hooks)."""

    def __init__(self, module: Any):
        self.total, self._start = 0.0, 0.0
        module.register_forward_pre_hook(self._pre)
        module.register_forward_hook(self._post)

    def _pre(self, *_: Any) -> None:
        self._start = time.thread_time()

    def _post(self, *_: Any) -> None:
        self.total += time.thread_time() - self._start

    def take(self) -> float:
        value, self.total = self.total, 0.0
        return value


def _worker(conn: Any, overrides: list[str], seed: int) -> None:
    import torch
    from hydra.core.hydra_config import HydraConfig
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from drivelab.config import compose
    from drivelab.training.imitation import ImitationModule

    try:
        torch.set_num_threads(1)
        cfg = compose(overrides, return_hydra_config=True)
        HydraConfig().set_config(cfg)
        torch.manual_seed(seed)
        dm = instantiate(cfg.data, num_workers=0)
        model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
        spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
        lit = ImitationModule(model=model_cfg, spec=spec, optimizer={}).train()
        opt_cfg = model_cfg.get("optimizer", {})
        opt = torch.optim.AdamW(
            lit.parameters(),
            lr=float(opt_cfg.get("lr", 1e-3)),
            weight_decay=float(opt_cfg.get("weight_decay", 0.0)),
            fused=bool(opt_cfg.get("fused", True)) or None,
        )
        timers = {k: _Timer(getattr(lit.model, k)) for k in ("encoder", "temporal", "planner")}
        loader = dm.train_dataloader()
        for _ in loader:  # one pass of data only: every shard open, as in steady training
            pass
        epoch, it = 0, iter(loader)
        dataset = dm._datasets["train"]
        conn.send(
            {
                "ready": True,
                "describe": dm.describe(),
                "windows_per_epoch": int(getattr(dataset, "num_windows", len(dataset))),
                "batches_per_epoch": len(loader),
            }
        )
        base = _rss_mb()
        while True:
            cmd = conn.recv()
            if cmd == "stop":
                conn.send({"peak_rss_mb": _rss_mb(), "base_rss_mb": base})
                return
            c0, w0 = time.thread_time(), time.perf_counter()
            try:
                batch = next(it)
            except StopIteration:
                epoch += 1  # what Lightning does at an epoch's start
                order = getattr(getattr(loader, "batch_sampler", None), "sampler", None)
                if hasattr(order, "set_epoch"):
                    order.set_epoch(epoch)
                it = iter(loader)
                batch = next(it)
            c1 = time.thread_time()
            for t in timers.values():
                t.take()
            opt.zero_grad(set_to_none=True)
            outputs = lit.model(batch)
            total, _ = lit.losses(batch, outputs)
            c2 = time.thread_time()
            total.backward()
            c3 = time.thread_time()
            opt.step()
            c4, w4 = time.thread_time(), time.perf_counter()
            windows = int(batch["waypoints"].shape[0])
            conn.send(
                {
                    "windows": windows,
                    "frames": int(outputs["frames_encoded"]),
                    "cpu_s": c4 - c0,
                    "wall_s": w4 - w0,
                    "loader_s": c1 - c0,
                    **{f"{k}_s": t.take() for k, t in timers.items()},
                    "forward_s": c2 - c1,
                    "backward_s": c3 - c2,
                    "optimizer_s": c4 - c3,
                }
            )
    except Exception as exc:  # noqa: BLE001 - report to the main process, which raises
        conn.send({"error": f"{type(exc).__name__}: {exc}"})


def timing_dataset(
    root: Path, episodes_per_scenario: int = 8, image: int = 64, seed: int = 0
) -> Path:
    """TEST DATA (random frames) with the default collection noise, for timing only."""
    import numpy as np
    from omegaconf import OmegaConf

    from drivelab.config import CONF_DIR
    from drivelab.data.manifest import Manifest
    from drivelab.data.shards import episode_id, write_episode
    from drivelab.sim.noise import ActionNoise
    from drivelab.sim.suite import SCENARIOS, suite_names

    noise_cfg = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "collect" / "default.yaml"))
    # a few episodes (the quick run) still need a validation split
    manifest = Manifest.load_or_create(
        root,
        image_size=image,
        bev_size=image,
        horizon=4,
        val_fraction=0.05 if episodes_per_scenario >= 8 else 0.3,
        collection={"note": "bench TEST data (random frames)"},
    )
    rng = np.random.default_rng(seed)
    for scenario, spec in ((n, SCENARIOS[n]) for n in suite_names()):
        for s in range(episodes_per_scenario):
            n = int(rng.integers(100, 230))
            noise = ActionNoise(**noise_cfg["noise"])
            noise.reset(scenario, s)
            perturbed = np.array([noise(np.zeros(2, np.float32))[1] for _ in range(n)])
            t = np.arange(n) * 0.1
            arrays = {
                "image": rng.integers(0, 255, (n, 3, image, image), dtype=np.uint8),
                "ego": np.tile(np.array([15.0, 0, 0, 0, 0], np.float32), (n, 1)),
                "command": np.ones(n, np.int8),
                "goal_xy": np.tile(np.array([30.0, 0.0], np.float32), (n, 1)),
                "bev": np.zeros((n, 6, image, image), np.uint8),
                "action": np.zeros((n, 2), np.float32),
                "pose": np.stack([15.0 * t, np.zeros(n), np.zeros(n)], 1).astype(np.float32),
                "neighbours": np.zeros((n, 8, 7), np.float32),
                "perturbed": perturbed,
            }
            meta = {
                "scenario": scenario,
                "ability": spec.ability,
                "seed": s,
                "expert": "test",
                "outcome": {
                    "success": True,
                    "crashed": False,
                    "timed_out": False,
                    "route_completion": 1.0,
                },
            }
            info = write_episode(root, episode_id(scenario, s), arrays, meta)
            manifest.add(manifest.record(info, meta))
    manifest.save()
    return root


def _summary(steps: list[dict[str, float]]) -> dict[str, Any]:
    windows = sum(s["windows"] for s in steps)
    med = {
        k: statistics.median(s[k] for s in steps)
        for k in (
            "cpu_s",
            "wall_s",
            "loader_s",
            "encoder_s",
            "temporal_s",
            "planner_s",
            "forward_s",
            "backward_s",
            "optimizer_s",
        )
    }
    per_window_cpu = [s["cpu_s"] / s["windows"] for s in steps]
    per_window_wall = [s["wall_s"] / s["windows"] for s in steps]
    cpu_total = sum(s["cpu_s"] for s in steps)
    parts = {
        k: sum(s[k] for s in steps) / cpu_total
        for k in ("loader_s", "encoder_s", "temporal_s", "planner_s", "backward_s", "optimizer_s")
    }
    parts["other_s"] = max(0.0, 1.0 - sum(parts.values()))
    per_window_ms = 1e3 * cpu_total / windows
    return {
        "steps": len(steps),
        "windows": windows,
        "windows_per_batch": windows / len(steps),
        "windows_per_s_cpu": 1.0 / statistics.median(per_window_cpu),
        "windows_per_s_wall": 1.0 / statistics.median(per_window_wall),
        "frames_per_window": sum(s["frames"] for s in steps) / windows,
        "step_ms_median": {k.removesuffix("_s"): 1e3 * v for k, v in med.items()},
        "cpu_share": {k.removesuffix("_s"): v for k, v in parts.items()},
        # the same split in thread CPU ms per trained window (what the paths compare in)
        "ms_per_window": {k.removesuffix("_s"): v * per_window_ms for k, v in parts.items()},
    }


def bench_batching(
    steps: int = 30,
    warmup: int = 3,
    data: Path | None = None,
    model: Sequence[str] = ("experiment=tex_drive",),
    paths: dict[str, list[str]] | None = None,
    seed: int = 0,
    generated_episodes: int = 8,
    envs: dict[str, dict[str, str]] | None = None,
) -> dict[str, Any]:
    """Time each path's training step, alternating the paths' workers step by step.

    ``generated_episodes``: episodes per scenario of the TEST dataset written when ``data``
    (default ``data/expert-small``) holds no dataset. ``envs``: environment variables of a
    path's worker process (e.g. ``THP_MEM_ALLOC_ENABLE=0``, :data:`HUGEPAGE_PATHS`)."""
    paths = dict(paths or DEFAULT_PATHS)
    tmp = None
    root = Path(data) if data is not None else Path("data/expert-small")
    generated = not (root / "manifest.json").is_file()
    if generated:
        tmp = tempfile.TemporaryDirectory(prefix="drivelab-bench-")
        root = timing_dataset(Path(tmp.name), episodes_per_scenario=generated_episodes)
    base = [
        *model,
        "scale=small",
        f"data.root={os.fspath(root.resolve())}",
        "data.source.train_windows=null",
    ]
    ctx = mp.get_context("spawn")
    workers: dict[str, tuple[Any, Any]] = {}
    info: dict[str, dict[str, Any]] = {}
    try:
        for name, overrides in paths.items():
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, [*base, *overrides], seed), daemon=True)
            # the spawned worker inherits the environment it starts in
            with mock.patch.dict(os.environ, (envs or {}).get(name, {})):
                proc.start()
            workers[name] = (parent, proc)
        for name, (conn, _) in workers.items():
            msg = conn.recv()
            if "error" in msg:
                raise RuntimeError(f"bench batching path {name!r}: {msg['error']}")
            info[name] = msg
        results: dict[str, list[dict[str, float]]] = {name: [] for name in paths}
        names = list(paths)
        for r in range(warmup + steps):
            for name in names if r % 2 == 0 else names[::-1]:
                conn = workers[name][0]
                conn.send("step")
                msg = conn.recv()
                if "error" in msg:
                    raise RuntimeError(f"bench batching path {name!r}: {msg['error']}")
                if r >= warmup:
                    results[name].append(msg)
        out: dict[str, Any] = {
            "data": os.fspath(root) if not generated else "generated TEST data (random frames)",
            "model": list(model),
            "steps": steps,
            "paths": {},
        }
        for name, (conn, proc) in workers.items():
            conn.send("stop")
            mem = conn.recv()
            proc.join(timeout=30)
            summary = _summary(results[name])
            summary.update(
                overrides=paths[name],
                describe=info[name]["describe"],
                windows_per_epoch=info[name]["windows_per_epoch"],
                batches_per_epoch=info[name]["batches_per_epoch"],
                peak_rss_mb=mem["peak_rss_mb"],
                peak_rss_over_start_mb=mem["peak_rss_mb"] - mem["base_rss_mb"],
            )
            out["paths"][name] = summary
        first, *rest = names
        out["speedup_over"] = first
        out["speedup"] = {
            n: {
                clock: out["paths"][n][f"windows_per_s_{clock}"]
                / out["paths"][first][f"windows_per_s_{clock}"]
                for clock in ("cpu", "wall")
            }
            for n in rest
        }
        return out
    finally:
        for _conn, proc in workers.values():
            if proc.is_alive():
                proc.terminate()
        if tmp is not None:
            tmp.cleanup()


def print_batching(res: dict[str, Any], console: Any) -> None:
    from rich.table import Table

    table = Table(
        title=f"window vs chunk batches, {' '.join(res['model'])} at scale small "
        f"({res['steps']} alternating training steps each; data: {res['data']}); "
        f"parts in thread CPU ms per trained window (share)"
    )
    parts = ("loader", "encoder", "temporal", "planner", "backward", "optimizer", "other")
    for c in (
        "path",
        "windows/batch",
        "windows/s cpu (wall)",
        "frames/window",
        "peak MB",
        *(f"{k} ms" for k in parts),
    ):
        table.add_column(c, justify="left" if c == "path" else "right")
    for name, p in res["paths"].items():
        ms, share = p["ms_per_window"], p["cpu_share"]
        table.add_row(
            name,
            f"{p['windows_per_batch']:.0f}",
            f"{p['windows_per_s_cpu']:.0f} ({p['windows_per_s_wall']:.0f})",
            f"{p['frames_per_window']:.2f}",
            f"{p['peak_rss_over_start_mb']:.0f}",
            *(f"{ms[k]:.2f} ({100 * share[k]:.0f}%)" for k in parts),
        )
    console.print(table)
    for name, s in res["speedup"].items():
        console.print(
            f"  {name} / {res['speedup_over']}: {s['cpu']:.2f}x windows/s (cpu), "
            f"{s['wall']:.2f}x (wall)"
        )
