"""``python -m bench.dreamer [--steps N] [--rounds R] [--no-sheeprl] [--out bench/dreamer.json]``:
drivelab's Dreamer (plugins/drivelab-dreamer) gradient steps per second beside sheeprl's
DreamerV3 at the same sizes, and the Think2Drive scales' own speeds (docs/think2drive.md).

- **Side by side:** sheeprl's XS (bench.dreamer_sheeprl) and drivelab's planner built at
  exactly XS's sizes (deter 256, 32 x 32 latents, dense 256 x 1 layer, CNN multiplier 24 over
  a 64 x 64 BEV, 15-step imagination, batch 16 x 64) on the same synthetic batch shapes, one
  torch thread each, in alternating rounds in one process (the machine is shared: medians
  of rounds that ran under the same load); the ratio is drivelab's steps/s over sheeprl's.
- **Scales:** world-model and actor-critic gradient steps/s at ``small`` and ``paper`` sizes
  (conf/rl_scale; the paper's networks on a CPU at batch 2 x 64, for reference: that scale
  is meant for a GPU).
- **Planning cost:** one closed-loop decision (``act_step`` on one observation) as a ratio to
  one simulator step of the straight-road scenarios (``--no-planning`` skips it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from bench import MATMUL_PRECISION  # sheeprl sets its config's for its run: pinned

#: sheeprl XS's sizes (bench.dreamer_sheeprl.sizes_of on dreamer_v3_XS)
XS = dict(deter=256, stoch=32, classes=32, hidden=256, units=256, layers=1, multiplier=24)
#: conf/rl_scale/{small,paper}.yaml's ``dreamer:`` sizes
SCALES = {
    "small": dict(
        deter=256,
        stoch=16,
        classes=16,
        hidden=128,
        units=128,
        layers=1,
        multiplier=16,
        bev=32,
        batch=16,
        seq=32,
    ),
    "paper": dict(
        deter=2048,
        stoch=32,
        classes=32,
        hidden=768,
        units=768,
        layers=4,
        multiplier=64,
        bev=128,
        batch=16,
        seq=64,
    ),
}


def build(sizes: dict[str, int], channels: int, bev: int, previous: int, batch: int, seq: int):
    """drivelab's encoder + planner, their optimisers (as drivelab.rl builds them), a batch."""
    from drivelab_dreamer.encoder import BEVStateEncoder
    from drivelab_dreamer.planner import DreamerPlanner

    enc = BEVStateEncoder(
        channels=channels,
        size=bev,
        previous=previous,
        multiplier=sizes["multiplier"],
        units=sizes["units"],
        layers=sizes["layers"],
    )
    planner = DreamerPlanner(
        in_dim=enc.out_dim,
        deter=sizes["deter"],
        stoch=sizes["stoch"],
        classes=sizes["classes"],
        rssm_hidden=sizes["hidden"],
        units=sizes["units"],
        layers=sizes["layers"],
        batch_size=batch,
        sequence_length=seq,
    )
    planner.bind_encoder(enc)
    opts = {}
    for name, (params, lr, extra) in planner.optimizer_groups().items():
        params = list(params) + (list(enc.parameters()) if name == planner.feature_group else [])
        opts[name] = torch.optim.Adam(params, lr=lr, fused=True, **extra)
    g = torch.Generator().manual_seed(0)
    first = torch.zeros(batch, seq, dtype=torch.bool)
    first[:, 0] = True
    terminal = torch.rand(batch, seq, generator=g) < 0.02
    batch_ = {
        "obs": {
            "bev": ((torch.rand(batch, seq, channels, bev, bev, generator=g) < 0.2) * 255).to(
                torch.uint8
            ),
            "ego_history": torch.randn(batch, seq, 3 * previous, generator=g),
            "ego": torch.randn(batch, seq, 5, generator=g),
            "goal": torch.randn(batch, seq, 5, generator=g),
        },
        "action": planner.table[torch.randint(0, planner.n_actions, (batch, seq), generator=g)],
        "reward": torch.randn(batch, seq, generator=g) * 0.5,
        "terminal": terminal,
        "first": first,
    }

    def features(obs):
        return enc(**{f: obs[f] for f in enc.reads}), obs["goal"], obs["ego"]

    return enc, planner, opts, batch_, features


def drivelab_steps(parts, steps: int) -> dict[str, list[float]]:
    """Time ``steps`` gradient steps: world model, actor-critic (imagination + both losses)."""
    enc, planner, opts, batch, features = parts
    out: dict[str, list[float]] = {"step": [], "world_model": [], "actor_critic": []}
    backward = torch.Tensor.backward
    for _ in range(steps):  # DreamerPlanner.update's two halves, timed apart
        t0 = time.perf_counter()
        roll, _ = planner.train_world_model(batch, features, opts["model"], backward)
        t1 = time.perf_counter()
        planner.train_behaviour(roll, batch["terminal"], opts, backward)
        t2 = time.perf_counter()
        out["step"].append(t2 - t0)
        out["world_model"].append(t1 - t0)
        out["actor_critic"].append(t2 - t1)
    return out


def _median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def drivelab_params(parts) -> dict[str, int]:
    """drivelab's parameter counts under sheeprl's part names (``params`` of
    bench.dreamer_sheeprl): the decoder is the BEV and vector heads together."""
    from bench.dreamer_sheeprl import _n_params as n  # the count sheeprl's side uses

    enc, planner = parts[0], parts[1]
    heads = planner.heads
    vector = getattr(heads, "vector", None)
    out = {
        "encoder": n(enc),
        "rssm": n(planner.rssm),
        "decoder": n(heads.bev) + (n(vector) if vector is not None else 0),
        "reward": n(heads.reward),
        "continue": n(heads.cont),
    }
    out["world_model"] = sum(out.values())
    out.update(actor=n(planner.actor), critic=n(planner.critic))
    return out


def drivelab_recipe(planner) -> dict[str, Any]:
    """drivelab's training recipe under sheeprl's names (``recipe`` of bench.dreamer_sheeprl)."""
    pred, dyn, rep = planner.beta
    return {
        "gamma": planner.gamma,
        "lmbda": planner.lam,
        "unimix": planner.unimix,
        "kl_dynamic": dyn,
        "kl_representation": rep,
        "kl_free_nats": planner.free_bits,
        "reward_and_decoder_scale": pred,
        "world_model_lr": planner.lrs["model"],
        "world_model_eps": planner.eps["model"],
        "world_model_clip_gradients": planner.clips["model"],
        "actor_lr": planner.lrs["actor"],
        "critic_lr": planner.lrs["critic"],
        "actor_critic_eps": planner.eps["actor"],
        "actor_clip_gradients": planner.clips["actor"],
        "critic_clip_gradients": planner.clips["critic"],
        "fused_adam": True,
        "ent_coef": planner.entropy,
        "slow_critic_tau": planner.slow_rate,
        "horizon": planner.imagination_horizon,
    }


def _ratio_interval(ours: list[list[float]], theirs: list[list[float]]) -> dict[str, Any]:
    """Per round, sheeprl's median s/step over drivelab's (drivelab's steps/s over sheeprl's),
    and the Student-t 95% interval of their mean over the rounds (NaN with one round)."""
    from drivelab.stats import mean_ci

    per_round = [_median(t) / _median(o) for o, t in zip(ours, theirs, strict=True)]
    mean, std, low, high = mean_ci(per_round)
    return {"ratio_rounds": per_round, "ratio_mean": mean, "ratio_ci": [low, high]}


#: sheeprl's own fast path, a row of its own: its losses compiled with torch.compile
#: (``algo.compile``, sheeprl's default mode; the first call compiles, minutes on a CPU)
SHEEPRL_COMPILED = ("algo.compile.enabled=True",)


def side_by_side(
    steps: int, rounds: int, channels: int, sheeprl: bool, compiled: bool = False
) -> dict[str, Any]:
    """sheeprl XS and drivelab at XS's sizes, alternating ``rounds`` rounds of ``steps``;
    ``compiled``: sheeprl with its losses compiled too (:data:`SHEEPRL_COMPILED`), a third
    side in every round (its compile, in the first round's untimed warm-up step, is
    reported apart as ``sheeprl_compiled_first_wall_s``)."""
    from bench.dreamer_sheeprl import sheeprl_grad_steps_per_s

    def peer_steps(extra: tuple[str, ...] = ()) -> dict[str, Any]:
        return sheeprl_grad_steps_per_s(
            {"bev": (channels, 64, 64), "vector": (10,)},
            30,
            size="XS",
            steps=steps,
            warmup=1,
            threads=1,
            overrides=[f"float32_matmul_precision={MATMUL_PRECISION}", *extra],
        )

    torch.set_num_threads(1)
    torch.set_float32_matmul_precision(MATMUL_PRECISION)
    parts = build(XS, channels, 64, 0, 16, 64)
    drivelab_steps(parts, 1)  # warm-up
    ours: dict[str, list[float]] = {"step": [], "world_model": [], "actor_critic": []}
    rounds_ours: list[list[float]] = []
    rounds_theirs: list[list[float]] = []  # sheeprl's steps, round by round
    rounds_compiled: list[list[float]] = []  # sheeprl's compiled steps, round by round
    peer: dict[str, Any] = {}
    first_compiled_wall = None
    for r in range(rounds):
        timed = drivelab_steps(parts, steps)
        for k, v in timed.items():
            ours[k] += v
        rounds_ours.append(timed["step"])
        if sheeprl:
            peer = peer_steps()
            rounds_theirs.append(list(peer["step_s"]))
        if sheeprl and compiled:
            t0 = time.perf_counter()
            fast = peer_steps(SHEEPRL_COMPILED)
            if first_compiled_wall is None:
                first_compiled_wall = time.perf_counter() - t0
            rounds_compiled.append(list(fast["step_s"]))
        print(
            f"round {r + 1}/{rounds}: drivelab {_median(timed['step']):.2f} s/step"
            + (f", sheeprl {_median(rounds_theirs[-1]):.2f} s/step" if rounds_theirs else "")
            + (f", compiled {_median(rounds_compiled[-1]):.2f} s/step" if rounds_compiled else ""),
            flush=True,
        )
    theirs = [t for steps_of in rounds_theirs for t in steps_of]
    result: dict[str, Any] = {
        "sizes": {
            **XS,
            "bev": [channels, 64, 64],
            "vector": 10,
            "actions": 30,
            "batch": 16,
            "seq": 64,
            "horizon": 15,
        },
        "matmul_precision": MATMUL_PRECISION,
        "drivelab_params": drivelab_params(parts),
        "drivelab_recipe": drivelab_recipe(parts[1]),
        "drivelab_s_per_step": _median(ours["step"]),
        "drivelab_world_model_s": _median(ours["world_model"]),
        "drivelab_actor_critic_s": _median(ours["actor_critic"]),
        "drivelab_steps": ours["step"],
    }
    if theirs:
        if peer["params"] != result["drivelab_params"]:
            from drivelab.errors import DrivelabError

            raise DrivelabError(
                f"bench.dreamer: the two sides' parameter counts differ (drivelab "
                f"{result['drivelab_params']}, sheeprl {peer['params']}): their times would "
                "not compare. Build drivelab's side at sheeprl's sizes (XS)."
            )
        result.update(
            sheeprl_version=peer.get("version"),
            sheeprl_sizes=peer["sizes"],
            sheeprl_params=peer["params"],
            sheeprl_recipe=peer["recipe"],
            sheeprl_s_per_step=_median(theirs),
            sheeprl_steps=theirs,
            ratio=_median(theirs) / _median(ours["step"]),
            **_ratio_interval(rounds_ours, rounds_theirs),
        )
    if rounds_compiled:
        fast_steps = [t for steps_of in rounds_compiled for t in steps_of]
        interval = _ratio_interval(rounds_ours, rounds_compiled)
        result.update(
            sheeprl_compiled_overrides=list(SHEEPRL_COMPILED),
            sheeprl_compiled_first_wall_s=first_compiled_wall,
            sheeprl_compiled_s_per_step=_median(fast_steps),
            sheeprl_compiled_steps=fast_steps,
            ratio_compiled=_median(fast_steps) / _median(ours["step"]),
            **{f"{k}_compiled": v for k, v in interval.items()},
        )
    return result


def scales(steps: int) -> dict[str, Any]:
    """World-model and actor-critic gradient steps/s at the Think2Drive scales' sizes."""
    out = {}
    for name, s in SCALES.items():
        torch.set_num_threads(1)
        n = steps if name == "small" else 1
        parts = build(s, 12, s["bev"], 4, s["batch"], s["seq"])
        drivelab_steps(parts, 1)
        t = drivelab_steps(parts, n)
        out[name] = {
            "world_model_steps_per_s": 1.0 / _median(t["world_model"]),
            "actor_critic_steps_per_s": 1.0 / _median(t["actor_critic"]),
            "steps_per_s": 1.0 / _median(t["step"]),
            "timed_steps": n,
        }
        print(name, out[name], flush=True)
    return out


def planning_cost(repeats: int = 200) -> dict[str, float]:
    """One decision of the ``small`` planner against one simulator step (straight roads)."""
    import numpy as np

    from drivelab.sim.suite import make_env

    torch.set_num_threads(1)
    s = SCALES["small"]
    enc, planner, _, batch, _ = build(s, 12, s["bev"], 4, 1, 2)
    obs = {k: v[:, 0] for k, v in batch["obs"].items()}
    state = planner.initial_state(1)
    first = torch.zeros(1, dtype=torch.bool)
    act = []
    with torch.inference_mode():
        for _ in range(repeats):
            t = time.perf_counter()
            ctx = enc(**{f: obs[f] for f in enc.reads})
            _, state = planner.act_step(ctx, obs["goal"], obs["ego"], state, first, True)
            act.append(time.perf_counter() - t)
    sim = []
    for name in ("main_road_merge", "overtake", "hard_brake", "cut_in", "speed_limit"):
        env = make_env(name, render=False)
        env.reset(seed=0)
        for _ in range(40):
            t = time.perf_counter()
            _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
            sim.append(time.perf_counter() - t)
            if term or trunc:
                env.reset(seed=1)
        env.close()
    return {
        "decision_ms": 1e3 * _median(act),
        "sim_step_ms": 1e3 * _median(sim),
        "ratio": _median(act) / _median(sim),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=3, help="timed steps per round and side")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--channels", type=int, default=12, help="BEV channels (static 4 + 2 x T)")
    ap.add_argument("--no-sheeprl", action="store_true")
    ap.add_argument(
        "--sheeprl-compiled",
        action="store_true",
        help="also sheeprl with algo.compile.enabled=True (its first step compiles: minutes)",
    )
    ap.add_argument("--no-scales", action="store_true")
    ap.add_argument("--no-planning", action="store_true")
    ap.add_argument("--out", default=None, help="write the result JSON here")
    args = ap.parse_args(argv)
    result: dict[str, Any] = {
        "xs": side_by_side(
            args.steps, args.rounds, args.channels, not args.no_sheeprl, args.sheeprl_compiled
        )
    }
    if not args.no_scales:
        result["scales"] = scales(args.steps)
    if not args.no_planning:
        result["planning"] = planning_cost()
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return result


if __name__ == "__main__":
    main()
