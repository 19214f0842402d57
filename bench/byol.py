"""``python -m bench.byol [--repeats R] [--steps S] [--quick] [--out FILE]``: BYOL-Drive speed.

Two sections (``--only``), random weights (cost does not depend on them), one torch thread:

1. ``train``: one training step (forward + losses + backward + AdamW step + the EMA update
   of the target encoder) of the BYOL world model at ``--scale`` (default ``small``: the
   sizes of experiment/byol/base.yaml ``byol.sizes``) on a chunk batch of 64 windows of
   64 x 64 frames (4 chunks of 16 windows after the K1 * stride = 4-frame warm-up, as
   ``data.chunks.length: 16`` cuts them: 80 frames), random uint8 frames and BEV; the rows
   ``full`` (with the target branch: ``predict: true``, U_φ, E_ξ and ``byol_pred``) and
   ``bev`` (without: ``predict: false``) side by side (:func:`bench.tex.measure`), and
   their ratio.
2. ``agent``: closed-loop planning cost as a fraction of one simulator step. ``--agents``
   (8, ``eval.batch_envs``) ``overtake`` envs are stepped in lockstep (zero action, reset
   when an episode ends) and their frames recorded (front camera and top-down), timing
   each simulator step; then ``--agents`` ModelAgents of the full row replay those frames
   with ``ModelAgent.act_batch`` (one batched call per step; ``eval.plan_every`` = 5: the
   state advances and the planner runs on every 5th frame, the PID holds the plan in
   between), all at one phase of the cycle, as evaluation's lockstep episodes start
   together. A step's agent time is shared by the agents; both sides are amortised over
   the 5-step cycle (:func:`bench.closed_loop._amortised`), in thread CPU and wall time.
   Replaying keeps the batch full (an untrained policy's crashes would shrink it) and the
   simulator's cost does not depend on the action. Goal: <= 0.10 in lockstep.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.closed_loop import _amortised
from bench.tex import measure

SECTIONS = ("train", "agent")
ROWS = ("full", "bev")  # with and without the target branch (experiment/byol_table4/<row>)
SCENARIO = "overtake"


def sizes(scale: str) -> dict[str, Any]:
    """``byol.sizes.<scale>`` of the plugin's experiment/byol/base.yaml."""
    from omegaconf import OmegaConf

    path = resources.files("drivelab_byol.conf") / "experiment" / "byol" / "base.yaml"
    table = OmegaConf.to_container(OmegaConf.load(str(path)).byol.sizes)
    if scale not in table:
        raise ValueError(f"unknown scale {scale!r}; byol.sizes has {list(table)}")
    return table[scale]


def spec_dict(image: int = 64) -> dict[str, Any]:
    """experiment/byol/base's data.spec: the front camera, K1 = 4 at stride 5, no ego input."""
    from drivelab.sim.camera import FrontCamera

    return {
        "image_channels": 3,
        "image_size": [image, image],
        "ego_dim": 5,
        "goal_dim": 5,
        "horizon": 4,
        "history": 4,
        "stride": 5,
        "ego_inputs": [],
        "sensor": "front",
        "sensor_settings": FrontCamera(size=image).settings,
    }


def model_config(row: str, scale: str = "small", image: int = 64) -> dict[str, Any]:
    """The model node of experiment/byol_table4/<row> at ``scale`` (what base.yaml's
    interpolations give): the encoder, world model and policy sizes, the row's losses."""
    from omegaconf import OmegaConf

    s = sizes(scale)
    state, grid, hidden = int(s["state"]), list(s["grid"]), int(s["hidden"])
    encoder = {
        "name": "byol",
        "in_channels": 3,
        "ego_dim": 5,
        "image_size": image,
        "widths": s["widths"],
        "blocks": s["blocks"],
        "lift_channels": s["lift"],
        "bev_channels": s["bev"],
        "depth": [2.0, 50.0, int(s["depth_bins"])],
        "grid": grid,
        "resolution": float(s["resolution"]),
        "ahead": 32.0,
        "state_channels": state,
    }
    path = resources.files("drivelab_byol.conf") / "experiment" / "byol_table4" / f"{row}.yaml"
    row_cfg = OmegaConf.load(str(path))
    temporal = {
        "name": "byol",
        "in_dim": 2 * state,
        "grid": grid,
        "hidden": hidden,
        "embed": hidden,
        "predictor_hidden": hidden,
        "predict": bool(row_cfg.model.temporal.predict),
    }
    root = OmegaConf.create({"model": {"encoder": encoder, "temporal": temporal}})
    root.model.losses = row_cfg.model.losses  # "${model.encoder.state_channels}", ...
    losses = OmegaConf.to_container(root.model.losses, resolve=True)
    planner = {
        "name": "mlp",
        "in_dim": int(s["context"]),
        "goal_dim": 5,
        "ego_dim": 5,
        "horizon": 4,
        "pool": "mean",
    }
    base = OmegaConf.load(str(resources.files("drivelab_byol.conf") / "experiment/byol/base.yaml"))
    return {
        "encoder": encoder,
        "temporal": temporal,
        "planner": planner,
        "losses": losses,
        "history_grad": bool(base.model.history_grad),
    }


def build(row: str, scale: str = "small", image: int = 64):
    from drivelab.training.imitation import ImitationModule

    torch.manual_seed(0)
    return ImitationModule(
        model=model_config(row, scale, image), spec=spec_dict(image), optimizer={}
    )


def build_full() -> Any:
    """The ``full`` row at ``small``, 64 px: ``python -m bench``'s ``byol`` planner family."""
    return build("full")


#: frames per window of the small front-camera dataset's chunk batches (train/frames_per_window
#: of the Table 4 runs: collection noise removes 2 of 3 windows, their frames stay)
FRAMES_PER_WINDOW = 3


def chunk_batch(
    spec: Any,
    windows: int = 64,
    per_chunk: int = 16,
    seed: int = 0,
    spacing: int = FRAMES_PER_WINDOW,
) -> dict:
    """A chunk batch as data.batching=chunks serves it: ``windows / per_chunk`` chunks, each
    K1 warm-up frames then ``per_chunk`` windows ``spacing`` frames apart, random uint8
    frames and BEV, random actions and waypoints."""
    from drivelab.compose import example_chunk_batch

    if windows % per_chunk:
        raise ValueError(f"windows={windows} must be a multiple of per_chunk={per_chunk}")
    chunks, k = windows // per_chunk, int(spec.history)
    length = k + per_chunk * spacing
    gen = torch.Generator().manual_seed(seed)
    b = example_chunk_batch(spec, chunks, length)
    ch = b["chunk"]
    ch["image"] = torch.randint(0, 256, ch["image"].shape, generator=gen, dtype=torch.uint8)
    ch["bev"] = (torch.rand(ch["bev"].shape, generator=gen) > 0.7).to(torch.uint8) * 255
    ch["action_interval"] = torch.rand(ch["action_interval"].shape, generator=gen) * 2 - 1
    pos = torch.arange(k, length, spacing)
    window = (torch.arange(chunks)[:, None] * length + pos[None, :]).flatten()
    lag = torch.arange(k, 0, -1)
    b["window_index"] = window
    b["history_index"] = window[:, None] - lag[None, :]
    b["history_mask"] = torch.ones(windows, k, dtype=torch.bool)
    b["goal"] = ch["goal"].flatten(0, 1)[window]
    b["ego"] = ch["ego"].flatten(0, 1)[window]
    b["action"] = ch["action"].flatten(0, 1)[window]
    b["waypoints"] = torch.rand(windows, spec.horizon, 2, generator=gen) * 5
    b["waypoint_mask"] = torch.ones(windows, spec.horizon, dtype=torch.bool)
    return b


def train_step_fn(module, batch: dict):
    """forward + losses + backward + AdamW step + the components' post-step hooks (EMA)."""
    model = module.model.train()
    opt = torch.optim.AdamW(module.parameters(), lr=5e-4, fused=True)

    def step():
        opt.zero_grad(set_to_none=True)
        total, _ = module.losses(batch, model(batch))
        total.backward()
        opt.step()
        model.after_optimizer_step(0.5)
        return total

    return step


def bench_train(
    repeats: int, scale: str = "small", windows: int = 64, per_chunk: int = 16, image: int = 64
) -> dict[str, Any]:
    torch.set_num_threads(1)
    modules = {row: build(row, scale, image) for row in ROWS}
    batch = chunk_batch(modules["full"].spec, windows, per_chunk)
    fns = {row: train_step_fn(m, batch) for row, m in modules.items()}
    times = measure(fns, repeats, warmup=1)
    out: dict[str, Any] = {
        "scale": scale,
        "windows": windows,
        "frames": int(batch["chunk"]["mask"].sum()),
        "image_size": image,
        "params": {row: sum(p.numel() for p in m.parameters()) for row, m in modules.items()},
        "trainable_params": {
            row: sum(p.numel() for p in m.parameters() if p.requires_grad)
            for row, m in modules.items()
        },
        "step_ms": times,
        "target_branch_ratio": {
            c: times["full"][c] / times["bev"][c] for c in ("cpu_ms", "wall_ms")
        },
    }
    return out


def _clocks() -> tuple[float, float]:
    """(wall, thread CPU) seconds."""
    import time

    return time.perf_counter(), time.thread_time()


def record_frames(
    steps: int, agents: int, image: int, scenario: str = SCENARIO
) -> tuple[list[list[dict]], dict[str, list[float]]]:
    """``steps`` lockstep frames of ``agents`` envs of ``scenario`` (front camera and
    top-down: the agent reads its sensor's field, SENSORS[spec.sensor]), each env stepped
    with the zero action and reset when its episode ends, and every env step's (wall,
    thread CPU) time. Recording itself is timed on neither side."""
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import make_env

    envs = [make_env(scenario) for _ in range(agents)]
    recorder = StepRecorder(image_size=image, bev=False, sensors=("topdown", "front"))
    seeds = iter(range(100_000))
    for env in envs:
        env.reset(seed=next(seeds))
    no_action = np.zeros(2, np.float32)
    frames: list[list[dict]] = []
    sim: dict[str, list[float]] = {"wall": [], "cpu": []}
    try:
        for _ in range(steps):
            frames.append([recorder.record(env, no_action) for env in envs])
            for env in envs:
                c0 = _clocks()
                _, _, term, trunc, _ = env.step(no_action)
                c1 = _clocks()
                sim["wall"].append(c1[0] - c0[0])
                sim["cpu"].append(c1[1] - c0[1])
                if term or trunc:
                    env.reset(seed=next(seeds))
    finally:
        for env in envs:
            env.close()
    return frames, sim


def bench_agent(
    steps: int = 300,
    agents: int = 8,
    scale: str = "small",
    image: int = 64,
    plan_every: int = 5,
    scenario: str = SCENARIO,
) -> dict[str, Any]:
    """Lockstep closed-loop cost (module docstring, section 2): ``ModelAgent.act_batch`` of
    ``agents`` agents of the full row replayed over recorded frames, all at the same phase
    of the planning cycle (as evaluation's lockstep episodes start together), against the
    simulator step of the recording."""
    from drivelab.eval.agent import ModelAgent
    from drivelab.sim.control import PIDController

    torch.set_num_threads(1)
    module = build("full", scale, image).eval()
    crew = [ModelAgent(module, PIDController(), plan_every=plan_every) for _ in range(agents)]
    frames, sim = record_frames(steps, agents, image, scenario)
    cycle = math.lcm(plan_every, int(module.spec.stride))
    sim_phases = [t % cycle for t in range(steps) for _ in range(agents)]
    infer: dict[str, list[float]] = {"wall": [], "cpu": []}
    plans: dict[str, list[float]] = {"wall": [], "cpu": []}
    holds: dict[str, list[float]] = {"wall": [], "cpu": []}
    no_env = [None] * agents  # the held plan's pose comes from the record
    for agent in crew:
        agent.reset()
    for recs in frames:
        c0 = _clocks()
        ModelAgent.act_batch(crew, no_env, recs)
        c1 = _clocks()
        for k, c in enumerate(("wall", "cpu")):
            infer[c].append((c1[k] - c0[k]) / agents)
            (plans if crew[0].planned else holds)[c].append(c1[k] - c0[k])
    phases = [t % cycle for t in range(steps)]
    out: dict[str, Any] = {
        "scenario": scenario,
        "agents": agents,
        "steps": steps,
        "plan_every": plan_every,
        "cycle_steps": cycle,
    }
    for c in ("wall", "cpu"):
        m_sim = _amortised(sim[c], sim_phases)
        m_agent = _amortised(infer[c], phases)
        out[c] = {
            "sim_step_ms": 1e3 * m_sim,
            "agent_per_env_step_ms": 1e3 * m_agent,
            "agent_over_sim": m_agent / m_sim,
            "plan_call_ms": 1e3 * statistics.median(plans[c]),
            "hold_call_ms": 1e3 * statistics.median(holds[c]),
            "plan_call_over_sim_step": statistics.median(plans[c]) / m_sim,
        }
    out["agent_over_sim"] = out["cpu"]["agent_over_sim"]
    out["goal"] = 0.10
    return out


def print_tables(res: dict[str, Any]) -> None:
    if "train" in res:
        tr = res["train"]
        print(
            f"\ntraining step, {tr['windows']} windows / {tr['frames']} frames of "
            f"{tr['image_size']} px, scale {tr['scale']} (ms, median cpu / wall)"
        )
        for row, v in tr["step_ms"].items():
            print(
                f"  {row:6s} {v['cpu_ms']:9.1f} {v['wall_ms']:9.1f}   params {tr['params'][row]:,}"
            )
        r = tr["target_branch_ratio"]
        print(f"  with / without the target branch: {r['cpu_ms']:.2f} cpu, {r['wall_ms']:.2f} wall")
    if "agent" in res:
        a = res["agent"]
        print(
            f"\nclosed loop, {a['agents']} agents in lockstep on {a['scenario']}, plan every "
            f"{a['plan_every']} (thread cpu / wall)"
        )
        for c in ("cpu", "wall"):
            v = a[c]
            print(
                f"  {c:4s}: sim step {v['sim_step_ms']:.2f} ms, agent per env step "
                f"{v['agent_per_env_step_ms']:.2f} ms -> {v['agent_over_sim']:.3f} of a sim step "
                f"(goal <= {a['goal']}); one lockstep planning call {v['plan_call_ms']:.1f} ms"
            )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m bench.byol",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--repeats", type=int, default=10, help="training steps timed per row")
    parser.add_argument("--steps", type=int, default=300, help="closed-loop simulator steps")
    parser.add_argument("--agents", type=int, default=8, help="envs in lockstep")
    parser.add_argument("--scale", default="small", help="byol.sizes entry (smoke | small | paper)")
    parser.add_argument("--quick", action="store_true", help="few repeats (a smoke run)")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--out", type=Path, default=Path("bench/byol.json"))
    args = parser.parse_args(argv)
    repeats, steps = (2, 30) if args.quick else (args.repeats, args.steps)
    res: dict[str, Any] = {}
    if "train" in args.only:
        res["train"] = bench_train(repeats, args.scale)
    if "agent" in args.only:
        res["agent"] = bench_agent(steps, args.agents, args.scale)
    print_tables(res)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"\nwritten to {args.out}")
    return res


if __name__ == "__main__":
    main()
