"""``python -m bench.closed_loop``: collection and evaluation throughput, agent cost, bytes/frame.

Side by side in one run (shared machines are noisy: read the ratios): expert collection
with 1 and 2 worker processes (target >= 1.8x with 2 on a 2-core machine; beside it the
speed-up the machine gives an ideal pure-Python job in the same run), closed-loop
evaluation episodes per minute with 1 and 2 workers, the default model's inference time
per simulator step (amortised over steps: planning every step, every ``eval.plan_every``
steps, and for ``eval.batch_envs`` envs in lockstep as evaluation runs) as a fraction of
the simulator's step time (target <= 10%), the cost of a torch call right after simulator
steps against the same call repeated (``cold``), and dataset bytes per frame. ``--only
agent`` runs one section.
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


def _warm(barrier: Any = None) -> None:
    """Import the collector and build each scenario once (a worker's start-up cost); the
    barrier holds every worker here until all have arrived, so each warms exactly once."""
    from drivelab.commands.collect import _collect_one  # noqa: F401 - the import is the warm-up
    from drivelab.sim.suite import make_env

    for scenario in SCENARIOS:
        make_env(scenario).close()
    if barrier is not None:
        barrier.wait()


def _spin(n: int) -> int:
    """Pure-Python CPU work with no shared state: the ideal parallel job."""
    total = 0
    for i in range(n):
        total += i * i % 7
    return total


def ideal_speedup(n: int = 15_000_000, repeats: int = 3) -> dict[str, float]:
    """What the machine gives an ideal job: two :func:`_spin` jobs one after the other vs in
    two warm worker processes (median of ``repeats``). A shared VM's two vCPUs can give
    well under 2x (host contention, clock boost that drops with two busy cores): read the
    collection speed-up against this ceiling, measured in the same run."""
    import multiprocessing as mp

    ratios = []
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(time.sleep, [0.2, 0.2])  # workers started
        for _ in range(repeats):
            t0 = time.perf_counter()
            _spin(n)
            _spin(n)
            t1 = time.perf_counter()
            pool.map(_spin, [n, n])
            ratios.append((t1 - t0) / (time.perf_counter() - t1))
    return {"speedup_2_over_1": statistics.median(ratios), "runs": ratios}


def collection_throughput(workers: int, episodes: int, root: Path) -> dict[str, float]:
    """Frames per second of expert collection with ``workers`` processes: steady state
    (``frames_per_s``, timed after every process has imported drivelab and built each
    scenario once) and with that start-up included (``frames_per_s_with_startup``)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from drivelab.commands.collect import _collect_one

    jobs = [(SCENARIOS[i % len(SCENARIOS)], 50_000 + i) for i in range(episodes)]
    settings = {"recorder": {"image_size": 64}}
    started = time.perf_counter()
    if workers == 1:
        _warm()
        warm = time.perf_counter()
        records = [_collect_one(s, seed, str(root), settings) for s, seed in jobs]
    else:
        ctx = mp.get_context("spawn")
        with ctx.Manager() as manager, ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            list(pool.map(_warm, [manager.Barrier(workers)] * workers))
            warm = time.perf_counter()
            records = list(
                pool.map(
                    _collect_one,
                    *zip(*jobs, strict=True),
                    [str(root)] * len(jobs),
                    [settings] * len(jobs),
                )
            )
    end = time.perf_counter()
    frames = sum(r["length"] for r in records)
    size = sum(r["size"] for r in records)
    return {
        "workers": workers,
        "episodes": episodes,
        "frames": frames,
        "wall_s": end - warm,
        "startup_s": warm - started,
        "frames_per_s": frames / (end - warm),
        "frames_per_s_with_startup": frames / (end - started),
        "bytes_per_frame": size / frames,
    }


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


def git_revision(rev: str) -> str:
    """The commit ``rev`` names in this checkout (what a before/after JSON records)."""
    import subprocess

    return subprocess.run(
        ["git", "rev-parse", "--verify", f"{rev}^{{commit}}"],
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()


def baseline_agent(rev: str, name: str = "ModelAgent") -> type:
    """The agent class ``name`` as committed at git revision ``rev``
    (``src/drivelab/eval/agent.py`` there, loaded beside the working tree's): the "before"
    of a before/after timed in one run (:func:`agent_cost`'s ``baseline``), so both see the
    same machine load."""
    import subprocess
    import types

    path = "src/drivelab/eval/agent.py"
    source = subprocess.run(
        ["git", "show", f"{rev}:{path}"],
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    module = types.ModuleType(f"drivelab_agent_at_{rev}")
    exec(compile(source, f"{rev}:{path}", "exec"), module.__dict__)  # noqa: S102 - our own file
    return getattr(module, name)


def rl_module(experiment: str, scale: str = "small") -> Any:
    """The untrained ReinforcementModule of ``experiment`` (config ``rl``, e.g.
    ``think2drive/sac``) at ``scale``: what ``python -m drivelab.rl`` trains."""
    from drivelab.commands.rl import build_module
    from drivelab.config import compose

    torch_seed()
    return build_module(compose([f"experiment={experiment}", f"scale={scale}"], config_name="rl"))


def sac_module() -> Any:
    """Think2Drive's SAC at ``small``: ``python -m bench``'s ``sac`` family."""
    return rl_module("think2drive/sac")


def dreamer_module() -> Any:
    """Think2Drive's Dreamer at ``small``: ``python -m bench``'s ``dreamer`` family."""
    return rl_module("think2drive/dreamer")


def torch_seed() -> None:
    import torch

    torch.manual_seed(0)


def agent_cost(
    steps: int = 600,
    segment: int = 50,
    overrides: tuple[str, ...] = (),
    module: Any = None,
    baseline: type | None = None,
    threads: bool = True,
) -> dict[str, Any]:
    """Agent inference (encode + plan + PID) per simulator step vs the simulator step, in one
    run, for three settings: one env planning every step, one env planning every
    ``eval.plan_every`` steps (conf/eval/default.yaml, 5 = 2 Hz), and ``eval.batch_envs``
    envs in lockstep with one batched model call per step (what evaluation runs,
    drivelab.eval.rollout).

    The default model (untrained: its cost does not depend on its weights) drives paired
    ``segment``-step stretches of overtake from the same seeds in each setting, alternating
    which goes first, so all see the same machine load and none warms the others' caches.
    A lockstep step's agent time is shared equally by the envs in it. Amortised cost
    (:func:`_amortised`) over the cycle of ``lcm(plan_every, stride)`` steps from each
    segment start, the same estimator for the simulator (every env step), in CPU time
    (``cpu``: the process's, all threads; robust to a shared machine) and wall time
    (``wall``); 1 torch thread (against 2 in ``threads``, unless ``threads`` is False). A
    recurrent temporal module plans on its state's frames only: no ``plan_every_1`` then.
    ``overrides``: Hydra overrides for another model (``experiment=tex_drive``,
    ``model/planner=constant_velocity``); ``module``: an ImitationModule built elsewhere
    (its spec's sensor is the camera recorded), or an RL module (``acts``: PolicyAgents,
    settings ``act_every_<rl.action_repeat>`` for one env and ``..._batch_<B>`` in
    lockstep; its ``before`` acts one agent after the other, as the rollout did).
    ``baseline``: another agent class (:func:`baseline_agent`) driving one more setting,
    ``before/<lockstep key>``, in the same segments (``inference_over_sim_before``,
    ``lockstep_after_over_before``).

    Agent time is the whole ``act_batch`` call (input conversion, encode, plan, buffers,
    re-timing the held plan, PID), simulator time ``env.step`` alone; the recorder's frame
    (``record_ms``) is on neither side, as in evaluation (drivelab.eval.rollout).
    """
    import torch
    from omegaconf import OmegaConf

    from drivelab.config import compose
    from drivelab.eval.agent import ModelAgent, PolicyAgent
    from drivelab.sim.control import PIDController
    from drivelab.sim.record import StepRecorder, sensor_recorder
    from drivelab.sim.suite import make_env
    from drivelab.training.imitation import ImitationModule

    torch.manual_seed(0)
    cfg = compose(["scale=small", "data=synthetic", *overrides])
    if module is None:
        model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
        spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
        module = ImitationModule(model=model_cfg, spec=spec, optimizer={})
    module = module.eval()
    default, batch = int(cfg.eval.plan_every), int(cfg.eval.batch_envs)
    #: an RL policy (PolicyAgent): it decides every rl.action_repeat steps, reads no frame,
    #: and its "before" acted one agent at a time (the rollout batched model agents only)
    acts = bool(getattr(module, "acts", False))
    if acts:
        default = int(module.rl["action_repeat"])
        one_env = f"act_every_{default}"
        lockstep = f"{one_env}_batch_{batch}"
        settings = {one_env: (default, 1, PolicyAgent), lockstep: (default, batch, PolicyAgent)}
        cycle = default
    else:
        lockstep, one_env = f"plan_every_{default}_batch_{batch}", f"plan_every_{default}"
        settings = {
            "plan_every_1": (1, 1, ModelAgent),
            one_env: (default, 1, ModelAgent),
            lockstep: (default, batch, ModelAgent),
        }
        if getattr(module.model.temporal, "recurrent", False):  # plans on its state's frames
            del settings["plan_every_1"]
        cycle = math.lcm(default, int(module.spec.stride))
    if baseline is not None:
        settings[f"before/{lockstep}"] = (default, batch, baseline)

    def build(cls: type, p: int) -> Any:
        if acts:
            return cls(module)
        return cls(module, PIDController(**cfg.controller), plan_every=p)

    agents = {k: [build(cls, p) for _ in range(b)] for k, (p, b, cls) in settings.items()}
    envs = [make_env("overtake") for _ in range(batch)]
    recorder = None
    if not acts:
        sensors = sensor_recorder(module.spec)
        recorder = StepRecorder(image_size=module.spec.image_size, bev=False, **sensors)

    def step(key: str, live: list[Any], recs: list[dict[str, Any]]) -> list[np.ndarray]:
        """One control step of the setting's agents: one batched call, except an RL
        policy's "before", which acted one agent after the other."""
        agents_, envs_ = [a for a, _ in live], [e for _, e in live]
        if acts and key.startswith("before/"):
            return [a.act(e, r) for a, e, r in zip(agents_, envs_, recs, strict=True)]
        return type(agents_[0]).act_batch(agents_, envs_, recs)

    no_action = np.zeros(2, np.float32)
    clocks = ("wall", "cpu")
    infer = {c: {k: [] for k in settings} for c in clocks}
    sim: dict[str, list[float]] = {c: [] for c in clocks}
    record: dict[str, list[float]] = {c: [] for c in clocks}
    planned: dict[str, list[bool]] = {k: [] for k in settings}
    phases: dict[str, list[int]] = {k: [] for k in settings}
    sim_phases: list[int] = []
    order = list(settings)
    for seg in range(max(1, steps // segment)):
        for key in order if seg % 2 else order[::-1]:
            live = list(zip(agents[key], envs, strict=False))
            for i, (agent, env) in enumerate(live):
                env.reset(seed=seg * batch + i)
                agent.reset(env)
            for t in range(segment):
                recs = []
                for _, env in live:
                    c0 = _clocks()
                    recs.append({} if recorder is None else recorder.record(env, no_action))
                    c1 = _clocks()
                    for k, c in enumerate(clocks):
                        record[c].append(c1[k] - c0[k])
                c1 = _clocks()
                actions = step(key, live, recs)
                c2 = _clocks()
                for k, c in enumerate(clocks):
                    infer[c][key].append((c2[k] - c1[k]) / len(live))
                planned[key].append(t % default == 0 if acts else live[0][0].planned)
                phases[key].append(t % cycle)
                done = []
                for (_, env), action in zip(live, actions, strict=True):
                    c2 = _clocks()
                    _, _, term, trunc, _ = env.step(action)
                    c3 = _clocks()
                    for k, c in enumerate(clocks):
                        sim[c].append(c3[k] - c2[k])
                    sim_phases.append(t % cycle)
                    done.append(term or trunc)
                live = [x for x, d in zip(live, done, strict=True) if not d]
                if not live:
                    break
    for env in envs:
        env.close()
    out: dict[str, Any] = {
        "steps_per_setting": {k: len(v) for k, v in phases.items()},
        "segment_steps": segment,
        "cycle_steps": cycle,
        "default_plan_every": default,
        "default_batch_envs": batch,
    }
    for c in clocks:
        m_sim = _amortised(sim[c], sim_phases)
        res: dict[str, Any] = {
            "sim_step_ms": 1e3 * m_sim,
            "record_ms": 1e3 * statistics.median(record[c]),
        }
        for key in settings:
            amortised = _amortised(infer[c][key], phases[key])
            plans = [x for x, f in zip(infer[c][key], planned[key], strict=True) if f]
            holds = [x for x, f in zip(infer[c][key], planned[key], strict=True) if not f]
            res[key] = {
                "inference_ms": 1e3 * amortised,
                "inference_over_sim": amortised / m_sim,
                "plan_step_ms": 1e3 * statistics.median(plans),
                **({"other_step_ms": 1e3 * statistics.median(holds)} if holds else {}),
            }
        out[c] = res
    out["inference_over_sim"] = out["cpu"][lockstep]["inference_over_sim"]
    out["inference_over_sim_one_env"] = out["cpu"][one_env]["inference_over_sim"]
    if baseline is not None:
        before = out["cpu"][f"before/{lockstep}"]["inference_over_sim"]
        out["inference_over_sim_before"] = before
        out["lockstep_after_over_before"] = out["inference_over_sim"] / before
    if threads and not acts:
        env = make_env("overtake")
        env.reset(seed=0)
        out["threads"] = thread_cost(
            agents[order[0]][0], recorder.record(env, np.zeros(2, np.float32))
        )
        env.close()
    return out


def thread_cost(agent, rec: dict[str, np.ndarray], repeats: int = 300) -> dict[str, float]:
    """Median encode + plan + PID (a plan_every=1 step) with 1 and 2 torch threads,
    interleaved; wall and CPU (all threads) time."""
    times: dict[str, list[float]] = {
        f"{n}_thread_{c}_ms": [] for n in (1, 2) for c in ("wall", "cpu")
    }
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


def cold_cost(repeats: int = 200) -> dict[str, Any]:
    """Why batching pays: median CPU time of a call made right after 5 simulator steps (as an
    agent's plan call is) against the same call repeated at once, for a torch allocation, a
    numpy op and the default model's encode + plan at batch 1 and at ``eval.batch_envs``."""
    import torch
    from omegaconf import OmegaConf

    from drivelab.config import compose
    from drivelab.eval.agent import model_inputs
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import make_env
    from drivelab.training.imitation import ImitationModule

    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    cfg = compose(["scale=small", "data=synthetic"])
    spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
    module = ImitationModule(
        model=OmegaConf.to_container(cfg.model, resolve=True), spec=spec, optimizer={}
    ).eval()
    model, batch = module.model, int(cfg.eval.batch_envs)
    env, recorder = make_env("overtake"), StepRecorder(image_size=spec["image_size"], bev=False)
    env.reset(seed=0)
    no_action = np.zeros(2, np.float32)
    image, ego, goal = model_inputs(recorder.record(env, no_action), module.spec.ego_inputs)
    small = np.ones(4)

    def forward(b: int) -> None:
        tokens = model.encode(image.expand(b, -1, -1, -1), ego.expand(b, -1))
        model.plan(
            tokens,
            tokens.new_zeros(b, 0, *tokens.shape[1:]),
            torch.zeros(b, 0, dtype=torch.bool),
            goal.expand(b, -1),
            ego.expand(b, -1),
        )

    calls = {
        "torch.empty(16, 32, 32)": lambda: torch.empty(16, 32, 32),
        "numpy add (4 floats)": lambda: small + 1.0,
        "encode + plan, batch 1": lambda: forward(1),
        f"encode + plan, batch {batch}": lambda: forward(batch),
    }
    times: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in calls}
    with torch.inference_mode():
        for i in range(repeats):
            for key, call in calls.items():
                for _ in range(5):
                    _, _, term, trunc, _ = env.step(no_action)
                    if term or trunc:
                        env.reset(seed=i)
                    recorder.record(env, no_action)
                c0 = time.process_time()
                call()
                c1 = time.process_time()
                call()
                times[key][0].append(c1 - c0)
                times[key][1].append(time.process_time() - c1)
    env.close()
    torch.set_num_threads(threads)
    return {
        k: {"after_sim_ms": 1e3 * statistics.median(a), "repeated_ms": 1e3 * statistics.median(b)}
        for k, (a, b) in times.items()
    }


def eval_throughput(episodes: int, workers: int) -> dict[str, float]:
    from hydra.core.hydra_config import HydraConfig

    from drivelab.commands.evaluate import eval_settings, evaluate
    from drivelab.config import compose

    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(
            ["scale=small", "data=synthetic", f"paths.root_dir={tmp}", f"paths.output_dir={tmp}"],
            return_hydra_config=True,
        )
        HydraConfig().set_config(cfg)
        settings = eval_settings(cfg)
        started = time.perf_counter()
        report = evaluate(
            "constant_velocity",
            settings,
            SCENARIOS,
            episodes,
            200_000,
            workers,
            None,
            gifs_per_scenario=0,
        )
    wall = time.perf_counter() - started
    return {
        "episodes": len(report["episodes"]),
        "workers": workers,
        "wall_s": wall,
        "episodes_per_minute": 60 * len(report["episodes"]) / wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.closed_loop", description=__doc__)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--steps", type=int, default=600, help="agent-cost control steps")
    parser.add_argument(
        "--only",
        choices=["collection", "agent", "cold", "evaluation"],
        nargs="+",
        default=["collection", "agent", "cold", "evaluation"],
        help="sections to run",
    )
    parser.add_argument(
        "--overrides",
        nargs="*",
        default=[],
        help="Hydra overrides for the agent section's model, e.g. "
        "experiment=tex_drive (default: the default model)",
    )
    parser.add_argument("--out", type=Path, default=Path("bench/closed_loop.json"))
    args = parser.parse_args()
    results: dict[str, Any] = {}
    if "collection" in args.only:
        with tempfile.TemporaryDirectory() as tmp:
            one = collection_throughput(1, args.episodes, Path(tmp) / "w1")
            two = collection_throughput(2, args.episodes, Path(tmp) / "w2")
        results["collection"] = {
            "1_worker": one,
            "2_workers": two,
            "speedup_2_over_1": two["frames_per_s"] / one["frames_per_s"],
            "speedup_with_startup": (
                two["frames_per_s_with_startup"] / one["frames_per_s_with_startup"]
            ),
            "ideal_job": ideal_speedup(),
        }
    if "agent" in args.only:
        results["agent"] = agent_cost(args.steps, overrides=tuple(args.overrides))
        results["agent"]["overrides"] = args.overrides
    if "cold" in args.only:
        results["cold_calls"] = cold_cost()
    if "evaluation" in args.only:
        # 1, 2, 2, 1 workers (ABBA: both see the same drift in the machine's load); wall
        # time of the whole evaluate() call, the workers' start-up included
        per_scenario = max(1, args.episodes // len(SCENARIOS))
        runs: dict[int, list[dict[str, float]]] = {1: [], 2: []}
        for workers in (1, 2, 2, 1):
            runs[workers].append(eval_throughput(per_scenario, workers))
        rate = {w: statistics.fmean(r["episodes_per_minute"] for r in runs[w]) for w in runs}
        results["evaluation"] = {
            "1_worker": runs[1],
            "2_workers": runs[2],
            "episodes_per_minute_1_worker": rate[1],
            "episodes_per_minute_2_workers": rate[2],
            "speedup_2_over_1": rate[2] / rate[1],
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
