"""``python -m bench.closed_loop``: collection and evaluation throughput, agent cost, bytes/frame.

Side by side in one run (shared machines are noisy: read the ratios): expert collection
with 1 and 2 worker processes (target >= 1.8x with 2 on a 2-core machine), closed-loop
evaluation episodes per minute, the default model's inference time (amortised over steps,
planning every step and every ``eval.plan_every`` steps) as a fraction of the simulator's
step time (target <= 10%), and dataset bytes per frame. ``--only agent`` runs one section.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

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


def _amortised(times: list[float], phases: list[int]) -> float:
    """Mean over the phases of a planning cycle of each phase's median step time: the cost
    per step amortised over the cycle, robust to the shared machine's pre-emption spikes."""
    by_phase: dict[int, list[float]] = {}
    for t, p in zip(times, phases, strict=True):
        by_phase.setdefault(p, []).append(t)
    return statistics.fmean(statistics.median(v) for v in by_phase.values())


def _clocks() -> tuple[float, float]:
    """(wall, CPU) seconds: the process's CPU time leaves out the time it waits for a core."""
    return time.perf_counter(), time.process_time()


def agent_cost(steps: int = 600, segment: int = 50) -> dict[str, Any]:
    """Agent inference (encode + plan + PID) per step with plan_every = 1 and with the
    eval default (conf/eval/default.yaml, 5 = 2 Hz), vs the simulator step, in one run.

    The default model (untrained: its cost does not depend on its weights) drives paired
    ``segment``-step stretches of overtake from the same seeds, plan_every = 1 and the
    default alternating (which one goes first too), so both see the same machine load and
    neither warms the other's caches. Amortised cost (:func:`_amortised`) over the cycle of
    ``lcm(plan_every, stride)`` steps from each segment start, the same estimator for the
    simulator (all segments), in CPU time (``cpu``: the process's, all threads; robust to a
    shared machine) and wall time (``wall``); 1 torch thread (against 2 in ``threads``).
    """
    import torch
    from omegaconf import OmegaConf

    from drivelab.agent import ModelAgent
    from drivelab.config import compose
    from drivelab.sim.control import PIDController
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import make_env
    from drivelab.training.imitation import ImitationModule

    torch.manual_seed(0)
    cfg = compose(["scale=small", "data=synthetic"])
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
    module = ImitationModule(model=model_cfg, spec=spec, optimizer={}).eval()
    default = int(cfg.eval.plan_every)
    agents = {p: ModelAgent(module, PIDController(**cfg.controller), plan_every=p)
              for p in (1, default)}
    env = make_env("overtake")
    recorder = StepRecorder(image_size=spec["image_size"], bev=False)
    cycle = math.lcm(default, int(spec["stride"]))
    clocks = ("wall", "cpu")
    infer = {c: {p: [] for p in agents} for c in clocks}
    sim: dict[str, list[float]] = {c: [] for c in clocks}
    record: dict[str, list[float]] = {c: [] for c in clocks}
    planned: dict[int, list[bool]] = {p: [] for p in agents}
    phases: dict[int, list[int]] = {p: [] for p in agents}
    sim_phases: list[int] = []
    order = list(agents)
    for seg in range(max(1, steps // segment)):
        for p in order if seg % 2 else order[::-1]:
            agent = agents[p]
            env.reset(seed=seg)
            agent.reset(env)
            for t in range(segment):
                c0 = _clocks()
                rec = recorder.record(env, np.zeros(2, np.float32))
                c1 = _clocks()
                action = agent.act(env, rec)
                c2 = _clocks()
                _, _, term, trunc, _ = env.step(action)
                c3 = _clocks()
                for k, c in enumerate(clocks):
                    record[c].append(c1[k] - c0[k])
                    infer[c][p].append(c2[k] - c1[k])
                    sim[c].append(c3[k] - c2[k])
                planned[p].append(agent.planned)
                phases[p].append(t % cycle)
                sim_phases.append(t % cycle)
                if term or trunc:
                    break
    env.close()
    out: dict[str, Any] = {"steps_per_agent": {p: len(v) for p, v in phases.items()},
                           "segment_steps": segment, "cycle_steps": cycle,
                           "default_plan_every": default}
    for c in clocks:
        m_sim = _amortised(sim[c], sim_phases)
        res: dict[str, Any] = {"sim_step_ms": 1e3 * m_sim,
                               "record_ms": 1e3 * statistics.median(record[c])}
        for p in agents:
            amortised = _amortised(infer[c][p], phases[p])
            plans = [x for x, f in zip(infer[c][p], planned[p], strict=True) if f]
            holds = [x for x, f in zip(infer[c][p], planned[p], strict=True) if not f]
            res[f"plan_every_{p}"] = {
                "inference_ms": 1e3 * amortised, "inference_over_sim": amortised / m_sim,
                "plan_step_ms": 1e3 * statistics.median(plans),
                **({"other_step_ms": 1e3 * statistics.median(holds)} if holds else {})}
        out[c] = res
    out["inference_over_sim"] = out["cpu"][f"plan_every_{default}"]["inference_over_sim"]
    env = make_env("overtake")
    env.reset(seed=0)
    out["threads"] = thread_cost(agents[1], recorder.record(env, np.zeros(2, np.float32)))
    env.close()
    return out


def thread_cost(agent, rec: dict[str, np.ndarray], repeats: int = 300) -> dict[str, float]:
    """Median encode + plan + PID (a plan_every=1 step) with 1 and 2 torch threads,
    interleaved; wall and CPU (all threads) time."""
    times: dict[str, list[float]] = {f"{n}_thread_{c}_ms": [] for n in (1, 2)
                                     for c in ("wall", "cpu")}
    threads = agent.torch_threads
    for _ in range(repeats):
        for n in (1, 2):
            agent.torch_threads = n
            c0 = _clocks()
            agent.act(None, rec)
            c1 = _clocks()
            times[f"{n}_thread_wall_ms"].append(c1[0] - c0[0])
            times[f"{n}_thread_cpu_ms"].append(c1[1] - c0[1])
    agent.torch_threads = threads
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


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
    parser.add_argument("--steps", type=int, default=600, help="agent-cost control steps")
    parser.add_argument("--only", choices=["collection", "agent", "evaluation"], nargs="+",
                        default=["collection", "agent", "evaluation"], help="sections to run")
    parser.add_argument("--out", type=Path, default=Path("bench/closed_loop.json"))
    args = parser.parse_args()
    results: dict[str, Any] = {}
    if "collection" in args.only:
        with tempfile.TemporaryDirectory() as tmp:
            one = collection_throughput(1, args.episodes, Path(tmp) / "w1")
            two = collection_throughput(2, args.episodes, Path(tmp) / "w2")
        results["collection"] = {"1_worker": one, "2_workers": two,
                                 "speedup_2_over_1": two["frames_per_s"] / one["frames_per_s"]}
    if "agent" in args.only:
        results["agent"] = agent_cost(args.steps)
    if "evaluation" in args.only:
        results["evaluation"] = eval_throughput(max(1, args.episodes // len(SCENARIOS)), 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
