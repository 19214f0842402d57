"""``python -m bench.closed_loop``: collection and evaluation throughput, agent cost, bytes/frame.

Side by side in one run (shared machines are noisy: read the ratios): expert collection
with 1 and 2 worker processes (target >= 1.8x with 2 on a 2-core machine), closed-loop
evaluation episodes per minute, the default model's inference time as a fraction of the
simulator's step time (target <= 10%), and dataset bytes per frame.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

SCENARIOS = ["overtake", "hard_brake", "main_road_merge", "speed_limit"]


def collection_throughput(workers: int, episodes: int, root: Path) -> dict[str, float]:
    """Frames per second of expert collection with ``workers`` processes."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from drivelab.collect import _collect_one

    jobs = [(SCENARIOS[i % len(SCENARIOS)], 50_000 + i) for i in range(episodes)]
    settings = {"recorder": {"image_size": 64}}
    started = time.perf_counter()
    if workers == 1:
        records = [_collect_one(s, seed, str(root), settings) for s, seed in jobs]
    else:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            records = list(pool.map(_collect_one, *zip(*jobs, strict=True),
                                    [str(root)] * len(jobs), [settings] * len(jobs)))
    wall = time.perf_counter() - started
    frames = sum(r["length"] for r in records)
    size = sum(r["size"] for r in records)
    return {"workers": workers, "episodes": episodes, "frames": frames, "wall_s": wall,
            "frames_per_s": frames / wall, "bytes_per_frame": size / frames}


def agent_cost(steps: int = 200) -> dict[str, float]:
    """Median model inference (encode + plan + PID) vs simulator step, same env, same steps."""
    import torch

    from drivelab.agent import ModelAgent
    from drivelab.config import compose
    from drivelab.sim.control import PIDController
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import make_env
    from drivelab.training.imitation import ImitationModule

    torch.set_num_threads(1)
    cfg = compose(["scale=small", "data=synthetic"])
    from omegaconf import OmegaConf

    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
    module = ImitationModule(model=model_cfg, spec=spec, optimizer={}).eval()
    agent = ModelAgent(module, PIDController(**cfg.controller))
    env = make_env("overtake")
    env.reset(seed=0)
    agent.reset(env)
    recorder = StepRecorder(image_size=spec["image_size"], bev=False)
    infer, sim, record = [], [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        rec = recorder.record(env, np.zeros(2, np.float32))
        t1 = time.perf_counter()
        action = agent.act(env, rec)
        t2 = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        t3 = time.perf_counter()
        record.append(t1 - t0)
        infer.append(t2 - t1)
        sim.append(t3 - t2)
        if term or trunc:
            env.reset(seed=len(sim))
            agent.reset(env)
    env.close()
    m_inf, m_sim = statistics.median(infer), statistics.median(sim)
    return {"inference_ms": 1e3 * m_inf, "sim_step_ms": 1e3 * m_sim,
            "record_ms": 1e3 * statistics.median(record), "inference_over_sim": m_inf / m_sim}


def eval_throughput(episodes: int, workers: int) -> dict[str, float]:
    from hydra.core.hydra_config import HydraConfig

    from drivelab.config import compose
    from drivelab.evaluate import eval_settings, evaluate

    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(["scale=small", "data=synthetic", f"paths.root_dir={tmp}",
                       f"paths.output_dir={tmp}"], return_hydra_config=True)
        HydraConfig().set_config(cfg)
        settings = eval_settings(cfg)
        started = time.perf_counter()
        report = evaluate("constant_velocity", settings, SCENARIOS, episodes, 200_000, workers,
                          None, gifs_per_scenario=0)
    wall = time.perf_counter() - started
    return {"episodes": len(report["episodes"]), "workers": workers, "wall_s": wall,
            "episodes_per_minute": 60 * len(report["episodes"]) / wall}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.closed_loop", description=__doc__)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--out", type=Path, default=Path("bench/closed_loop.json"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        one = collection_throughput(1, args.episodes, Path(tmp) / "w1")
        two = collection_throughput(2, args.episodes, Path(tmp) / "w2")
    results = {
        "collection": {"1_worker": one, "2_workers": two,
                       "speedup_2_over_1": two["frames_per_s"] / one["frames_per_s"]},
        "agent": agent_cost(),
        "evaluation": eval_throughput(max(1, args.episodes // len(SCENARIOS)), 2),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
