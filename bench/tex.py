"""``python -m bench.tex [--repeats R] [--quick] [--out FILE]``: TEX-Drive speed benchmarks.

Three sections (``--only`` picks some), every number a median over repeats of thread CPU
time (``cpu_ms``, ``time.thread_time``: robust to the shared machine pre-empting us) with
wall time beside it (``wall_ms``), 1 torch thread, eval mode and ``inference_mode`` unless
a training step is timed, batch 1 unless stated:

1. ``emoe``: one E-MoE planner call (Eqs. 3-7) for N in {2, 4, 8, 16} at K3 = 2 and for K3 in
   {1..8} at N = 8, d = 64 (scale small): sparse top-K3 dispatch should make the cost follow
   K3, not N. Also at the large batch, where every expert some sample routes to runs once.
2. ``temporal``: KTP (Eqs. 1-2, K2 = 3) and TP (all K1 frames) for K1 in {4, 8, 12, 20, 32}.
3. ``rows``: the seven rows of TEX-Drive Table 4 (``experiment=tex_table4/<row>``,
   scale=small, random weights): the closed-loop planning step (encode the current frame,
   temporal over the K1-frame feature buffer, plan; also through ModelAgent.act), the full
   window forward (encode K1+1 frames + temporal + planner) as windows per second (Table 5's
   "FPS") at batch 1 and the large batch, and one training step (forward + backward, the
   composed losses; history frames encoded without gradient: ``model.history_grad: false``).
4. ``batching``: window batches against chunk batches of KTP + E-MoE at scale small, each
   path a real training loop on the on-disk data in its own process, alternated step by
   step (:mod:`bench.batching`): training windows per second, frames encoded per window,
   peak memory, and where the time goes.

Configurations compared with each other are timed round-robin in one loop (the order
reversed every round), so they share the machine's load: read the ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

#: Table 4 in the paper's order: row name -> (KTP column, E-MoE column)
ROWS: dict[str, tuple[str, str]] = {
    "none_single": ("✗", "✗"),
    "none_moe": ("✗", "MoE"),
    "none_emoe": ("✗", "✓"),
    "tp_single": ("TP", "✗"),
    "ktp_single": ("✓", "✗"),
    "tp_moe": ("TP", "MoE"),
    "ktp_emoe": ("✓", "✓"),
}
EXPERTS = (2, 4, 8, 16)  # N swept at K3 = 2
TOP_KS = tuple(range(1, 9))  # K3 swept at N = 8
HISTORIES = (4, 8, 12, 20, 32)  # K1 swept for KTP (K2 = 3) and TP
SCALE = "small"
SECTIONS = ("emoe", "temporal", "rows", "batching")


# ---------------------------------------------------------------------------- timing


def measure(
    fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 2
) -> dict[str, dict[str, float]]:
    """Median thread-CPU and wall ms per call of each ``fns`` entry, timed round-robin.

    Every round calls each function once, in reversed order every other round, so all of
    them see the same machine load and none always follows the same neighbour.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    keys = list(fns)
    for _ in range(warmup):
        for k in keys:
            fns[k]()
    cpu: dict[str, list[float]] = {k: [] for k in keys}
    wall: dict[str, list[float]] = {k: [] for k in keys}
    for r in range(repeats):
        for k in keys if r % 2 == 0 else keys[::-1]:
            c0, w0 = time.thread_time(), time.perf_counter()
            fns[k]()
            c1, w1 = time.thread_time(), time.perf_counter()
            cpu[k].append(1e3 * (c1 - c0))
            wall[k].append(1e3 * (w1 - w0))
    return {
        k: {
            "cpu_ms": statistics.median(cpu[k]),
            "wall_ms": statistics.median(wall[k]),
            "repeats": repeats,
        }
        for k in keys
    }


def ratio(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """``a / b`` for both clocks."""
    return {"cpu": a["cpu_ms"] / b["cpu_ms"], "wall": a["wall_ms"] / b["wall_ms"]}


def slope(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares ms per unit of x."""
    return statistics.linear_regression(list(xs), list(ys)).slope


def inference(fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` under ``torch.inference_mode``."""

    def run() -> object:
        with torch.inference_mode():
            return fn()

    return run


# ---------------------------------------------------------------------------- building


def compose_row(row: str):
    """The composed config of one Table 4 row at scale small (data: the expert data's spec)."""
    from drivelab.config import compose

    if row not in ROWS:
        raise ValueError(
            f"unknown Table 4 row {row!r} (experiment=tex_table4/<row>); pick from {list(ROWS)}"
        )
    return compose([f"experiment=tex_table4/{row}", f"scale={SCALE}"])


def build_module(cfg):
    """The ImitationModule as drivelab.training.imitation builds it (random weights)."""
    from omegaconf import OmegaConf

    from drivelab.training.imitation import ImitationModule

    model = OmegaConf.to_container(cfg.model, resolve=True)
    spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
    return ImitationModule(model=model, spec=spec, optimizer=dict(model.get("optimizer", {})))


def node(cfg_node, **overrides: Any) -> dict[str, Any]:
    from omegaconf import OmegaConf

    return {**OmegaConf.to_container(cfg_node, resolve=True), **overrides}


def token_count(cfg) -> int:
    """N tokens per frame of the composed encoder."""
    from drivelab.compose import build_component

    return int(build_component("encoder", cfg.model.encoder).num_tokens)


def random_window(spec, batch: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """A window batch of the spec's shapes with random content and a full history."""
    out = spec.example_batch(batch)
    for key in ("image", "history_image"):
        out[key] = torch.rand(out[key].shape, generator=gen)
    for key in ("ego", "goal", "history_ego"):
        out[key] = torch.randn(out[key].shape, generator=gen)
    out["waypoints"] = torch.randn(out["waypoints"].shape, generator=gen) * 5.0
    return out


# ---------------------------------------------------------------------------- 1. E-MoE


def bench_emoe(
    repeats: int,
    warmup: int = 2,
    experts: Iterable[int] = EXPERTS,
    top_ks: Iterable[int] = TOP_KS,
    k3_fixed: int = 2,
    n_fixed: int = 8,
    batches: Iterable[int] = (1, 32),
) -> dict[str, Any]:
    """E-MoE planner call vs N (at K3 = ``k3_fixed``) and K3 (at N = ``n_fixed``).

    The planner node is ktp_emoe's (emoe.yaml at scale small) with num_experts, top_k
    overridden; the context is N_tok random tokens of width d, as the encoder emits.
    """
    from drivelab.compose import build_component

    experts, top_ks, batches = list(experts), list(top_ks), list(batches)
    cfg = compose_row("ktp_emoe")
    tokens, spec = token_count(cfg), cfg.data.spec
    gen = torch.Generator().manual_seed(0)
    pairs = sorted({(n, k3_fixed) for n in experts} | {(n_fixed, k) for k in top_ks})
    planners = {}
    for n, k in pairs:
        torch.manual_seed(0)
        planners[(n, k)] = build_component(
            "planner", node(cfg.model.planner, num_experts=n, top_k=k)
        ).eval()
    torch.manual_seed(0)
    single_cfg = compose_row("ktp_single").model.planner
    planners["single"] = build_component("planner", node(single_cfg)).eval()
    d = int(planners["single"].dim)
    inputs = {
        b: (
            torch.randn(b, tokens, d, generator=gen),
            torch.randn(b, int(spec.goal_dim), generator=gen),
            torch.randn(b, int(spec.ego_dim), generator=gen),
        )
        for b in batches
    }
    fns = {
        (key, b): inference(lambda p=p, x=inputs[b]: p(*x))
        for key, p in planners.items()
        for b in batches
    }
    times = measure(fns, repeats, warmup)
    configs = []
    for (key, b), t in times.items():
        if key == "single":
            continue
        with torch.inference_mode():
            active = planners[key](*inputs[b]).extras["active"]
        configs.append(
            {
                "N": key[0],
                "K3": key[1],
                "batch": b,
                **t,
                "experts_run": int(active.unique().numel()),
            }
        )
    out: dict[str, Any] = {
        "d": d,
        "context_tokens": tokens,
        "K3_fixed": k3_fixed,
        "N_fixed": n_fixed,
        "configs": configs,
        "single_decoder": [{"batch": b, **times[("single", b)]} for b in batches],
        "ratios": {},
        "slopes_ms": {},
    }
    for b in batches:
        by_n = {n: times[((n, k3_fixed), b)] for n in experts}
        by_k = {k: times[((n_fixed, k), b)] for k in top_ks}
        out["ratios"][f"batch_{b}"] = {
            f"N{max(experts)}_over_N{min(experts)}_at_K3_{k3_fixed}": ratio(
                by_n[max(experts)], by_n[min(experts)]
            ),
            f"K3_{max(top_ks)}_over_K3_{min(top_ks)}_at_N{n_fixed}": ratio(
                by_k[max(top_ks)], by_k[min(top_ks)]
            ),
            f"K3_{min(top_ks)}_over_single_decoder": ratio(by_k[min(top_ks)], times[("single", b)]),
        }
        if len(experts) > 1 and len(top_ks) > 1:
            out["slopes_ms"][f"batch_{b}"] = {
                f"per_expert_N_at_K3_{k3_fixed}": slope(
                    experts, [by_n[n]["cpu_ms"] for n in experts]
                ),
                f"per_active_expert_K3_at_N{n_fixed}": slope(
                    top_ks, [by_k[k]["cpu_ms"] for k in top_ks]
                ),
            }
    return out


# ---------------------------------------------------------------------------- 2. KTP vs TP


def bench_temporal(
    repeats: int,
    warmup: int = 2,
    histories: Iterable[int] = HISTORIES,
    k2: int = 3,
    batches: Iterable[int] = (1, 32),
) -> dict[str, Any]:
    """KTP (K2 = ``k2``) and TP forward over a full K1-frame buffer, for each K1 and batch.

    Nodes: ktp.yaml / tp.yaml as composed at scale small, ``history`` (K1) overridden;
    inputs: random current tokens [B,N,d] and history [B,K1,N,d], every frame real.
    """
    from drivelab.compose import build_component

    histories, batches = list(histories), list(batches)
    cfg_ktp, cfg_tp = compose_row("ktp_single"), compose_row("tp_single")
    tokens = token_count(cfg_ktp)
    nodes = {"ktp": node(cfg_ktp.model.temporal, k2=k2), "tp": node(cfg_tp.model.temporal)}
    d = int(nodes["tp"]["dim"])
    gen = torch.Generator().manual_seed(0)
    fns, modules = {}, {}
    for k1 in histories:
        for name, base in nodes.items():
            torch.manual_seed(0)
            modules[(name, k1)] = build_component("temporal", {**base, "history": k1}).eval()
        for b in batches:
            x = (
                torch.randn(b, tokens, d, generator=gen),
                torch.randn(b, k1, tokens, d, generator=gen),
                torch.ones(b, k1, dtype=torch.bool),
            )
            for name in nodes:
                fns[(name, k1, b)] = inference(lambda m=modules[(name, k1)], x=x: m(*x))
    times = measure(fns, repeats, warmup)
    out: dict[str, Any] = {
        "d": d,
        "context_tokens": tokens,
        "K2": k2,
        "configs": [
            {"module": name, "K1": k1, "batch": b, **t} for (name, k1, b), t in times.items()
        ],
        "ratios": {},
        "slopes_ms_per_frame": {},
    }
    lo, hi = min(histories), max(histories)
    for b in batches:
        r: dict[str, Any] = {
            f"{name}_K1_{hi}_over_K1_{lo}": ratio(times[(name, hi, b)], times[(name, lo, b)])
            for name in nodes
        }
        r["ktp_over_tp"] = {
            str(k1): ratio(times[("ktp", k1, b)], times[("tp", k1, b)]) for k1 in histories
        }
        out["ratios"][f"batch_{b}"] = r
        if len(histories) > 1:
            out["slopes_ms_per_frame"][f"batch_{b}"] = {
                name: slope(histories, [times[(name, k1, b)]["cpu_ms"] for k1 in histories])
                for name in nodes
            }
    return out


# ---------------------------------------------------------------------------- 3. Table 4 rows


class _Row:
    """One Table 4 row built for timing: module, agent, buffers and the timed callables."""

    def __init__(self, row: str, batch: int, gen: torch.Generator):
        from drivelab.eval.agent import ModelAgent
        from drivelab.sim.control import PIDController

        torch.manual_seed(0)
        cfg = compose_row(row)
        self.row = row
        self.module = build_module(cfg)
        self.model = self.module.model.eval()
        self.spec = self.module.spec
        self.k1 = int(self.spec.history)
        self.uses_history = bool(self.model.temporal.uses_history)
        self.batch1 = random_window(self.spec, 1, gen)
        self.batch = random_window(self.spec, batch, gen)
        b1 = self.batch1
        with torch.inference_mode():
            self.tokens = self.model.encode(b1["image"], b1["ego"])
            if self.uses_history:
                hist = self.model.encode(b1["history_image"][0], b1["history_ego"][0])
                self.history = hist.unsqueeze(0).clone()
                self.mask = torch.ones(1, self.k1, dtype=torch.bool)
            else:  # what ModelAgent hands a temporal module that reads no history
                self.history = self.tokens.new_zeros(1, 0, *self.tokens.shape[1:])
                self.mask = torch.zeros(1, 0, dtype=torch.bool)
            self.context = self.model.temporal(self.tokens, self.history, self.mask).context
        self.agent = ModelAgent(self.module, PIDController(**cfg.controller), plan_every=1)
        h, w = self.spec.image_size
        self.record = {
            "image": (np.asarray(torch.rand(3, h, w, generator=gen)) * 255).astype(np.uint8),
            "ego": np.array([20.0, 0.0, 0.0, 0.0, 0.0], np.float32),
            "command": np.int8(1),
            "goal_xy": np.array([60.0, 0.0], np.float32),
        }
        # fill the FIFO buffer: every one of the K1 frames a plan reads is real from here on
        for _ in range(self.k1 * int(self.spec.stride) + 1 if self.uses_history else 1):
            self.agent.act(None, self.record)
        self.params = sum(p.numel() for p in self.model.parameters())

    # batch-1 closed-loop parts (the agent's plan step): eval mode, inference_mode
    def encode(self):
        return self.model.encode(self.batch1["image"], self.batch1["ego"])

    def temporal(self):
        return self.model.temporal(self.tokens, self.history, self.mask)

    def planner(self):
        return self.model.planner(self.context, self.batch1["goal"], self.batch1["ego"])

    def step(self):
        """Encode the current frame, temporal over the K1-frame buffer, plan."""
        b1 = self.batch1
        tokens = self.model.encode(b1["image"], b1["ego"])
        return self.model.plan(tokens, self.history, self.mask, b1["goal"], b1["ego"])

    def agent_act(self):
        """ModelAgent.act with plan_every = 1: input conversion, encode, buffer, plan, PID."""
        return self.agent.act(None, self.record)

    def window(self, batch: dict[str, torch.Tensor]):
        return self.model(batch)

    def train_step(self):
        """Forward + losses + backward of the large batch (call in train mode: E-MoE moves M)."""
        self.model.zero_grad(set_to_none=True)
        total, _ = self.module.losses(self.batch, self.model(self.batch))
        total.backward()
        return total

    def experts_run(self) -> int | None:
        """Distinct experts the large batch routes to (the decoder calls per forward)."""
        with torch.inference_mode():
            extras = self.window(self.batch)["planner"]
        return int(extras["active"].unique().numel()) if "active" in extras else None


def bench_rows(
    repeats: int,
    heavy_repeats: int,
    warmup: int = 2,
    rows: Iterable[str] = tuple(ROWS),
    batch: int = 32,
) -> dict[str, Any]:
    """Per Table 4 row: the closed-loop step's parts at batch 1, windows per second at batch 1
    and ``batch``, and a training step of ``batch`` windows (all rows timed side by side)."""
    rows = list(rows)
    gen = torch.Generator().manual_seed(0)
    built = {row: _Row(row, batch, gen) for row in rows}
    light, window, train = {}, {}, {}
    for row, r in built.items():
        light.update(
            {
                (row, "encode"): inference(r.encode),
                (row, "temporal"): inference(r.temporal),
                (row, "planner"): inference(r.planner),
                (row, "step"): inference(r.step),
                (row, "agent_act"): r.agent_act,
                (row, "window_b1"): inference(lambda r=r: r.window(r.batch1)),
            }
        )
        window[(row, "window_big")] = inference(lambda r=r: r.window(r.batch))
        train[(row, "train_step")] = r.train_step
    # modes are set outside the timed calls: Module.train()/eval() walks every submodule,
    # which costs the MoE rows (8 decoders) ~0.5 ms more than the others at batch 1
    times = {**measure(light, repeats, warmup), **measure(window, heavy_repeats, min(warmup, 1))}
    try:
        for r in built.values():
            r.model.train()
        times.update(measure(train, heavy_repeats, min(warmup, 1)))
    finally:
        for r in built.values():
            r.model.eval()
    out: dict[str, Any] = {"batch": batch, "scale": SCALE, "rows": {}}
    for row, r in built.items():
        t = {
            part: times[(row, part)]
            for part in (
                "encode",
                "temporal",
                "planner",
                "step",
                "agent_act",
                "window_b1",
                "window_big",
                "train_step",
            )
        }
        frames = 1 + (r.k1 if r.uses_history else 0)
        out["rows"][row] = {
            "ktp": ROWS[row][0],
            "emoe": ROWS[row][1],
            "temporal": r.model.temporal.plugin_name,
            "planner": r.model.planner.plugin_name,
            "K1": r.k1,
            "frames_encoded_per_window": frames,
            "params": r.params,
            "history_grad": r.model.history_grad,
            "experts_run_big_batch": r.experts_run(),
            "step_b1": t["step"],
            "parts_b1": {p: t[p] for p in ("encode", "temporal", "planner")},
            "agent_act_b1": t["agent_act"],
            "window_b1": t["window_b1"],
            "window_big": t["window_big"],
            "fps_b1": {
                "cpu": 1e3 / t["window_b1"]["cpu_ms"],
                "wall": 1e3 / t["window_b1"]["wall_ms"],
            },
            "fps_big": {
                "cpu": 1e3 * batch / t["window_big"]["cpu_ms"],
                "wall": 1e3 * batch / t["window_big"]["wall_ms"],
            },
            "train_step_big": t["train_step"],
        }
    base = rows[0]
    out["ratios_over"] = base
    out["ratios"] = {
        row: {
            key: ratio(out["rows"][row][key], out["rows"][base][key])
            for key in ("step_b1", "agent_act_b1", "window_big", "train_step_big")
        }
        for row in rows
    }
    return out


# ---------------------------------------------------------------------------- report


def _f(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def print_tables(results: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=170)
    rep = results["repeats"]
    if "emoe" in results:
        e = results["emoe"]
        batches = sorted({c["batch"] for c in e["configs"]})
        table = Table(
            title=f"E-MoE planner per call, d={e['d']}, {e['context_tokens']} "
            f"context tokens (median of {rep['light']}; ms)"
        )
        table.add_column("N", justify="right")
        table.add_column("K3", justify="right")
        for b in batches:
            for c in (f"cpu B={b}", f"wall B={b}", f"experts run B={b}"):
                table.add_column(c, justify="right")
        by = {(c["N"], c["K3"], c["batch"]): c for c in e["configs"]}
        for n, k in sorted(
            {(c["N"], c["K3"]) for c in e["configs"]}, key=lambda p: (p[1] != e["K3_fixed"], p)
        ):
            cells = []
            for b in batches:
                c = by[(n, k, b)]
                cells += [_f(c["cpu_ms"]), _f(c["wall_ms"]), str(c["experts_run"])]
            table.add_row(str(n), str(k), *cells)
        cells = []
        for s in e["single_decoder"]:
            cells += [_f(s["cpu_ms"]), _f(s["wall_ms"]), "1"]
        table.add_row("single", "-", *cells)
        console.print(table)
        for b, r in e["ratios"].items():
            console.print(
                f"  {b}: "
                + ", ".join(f"{k} = {v['cpu']:.2f} (wall {v['wall']:.2f})" for k, v in r.items())
            )
        for b, s in e["slopes_ms"].items():
            console.print(
                f"  {b} slopes (cpu ms per unit): "
                + ", ".join(f"{k} = {v:.3f}" for k, v in s.items())
            )
    if "temporal" in results:
        t = results["temporal"]
        batches = sorted({c["batch"] for c in t["configs"]})
        table = Table(
            title=f"KTP (K2={t['K2']}) vs TP per call, {t['context_tokens']} tokens "
            f"x d={t['d']} per frame (median of {rep['light']}; ms)"
        )
        table.add_column("K1", justify="right")
        for b in batches:
            for c in (
                f"KTP cpu B={b}",
                f"TP cpu B={b}",
                f"KTP wall B={b}",
                f"TP wall B={b}",
                f"KTP/TP cpu B={b}",
            ):
                table.add_column(c, justify="right")
        by = {(c["module"], c["K1"], c["batch"]): c for c in t["configs"]}
        for k1 in sorted({c["K1"] for c in t["configs"]}):
            cells = []
            for b in batches:
                ktp, tp = by[("ktp", k1, b)], by[("tp", k1, b)]
                cells += [
                    _f(ktp["cpu_ms"]),
                    _f(tp["cpu_ms"]),
                    _f(ktp["wall_ms"]),
                    _f(tp["wall_ms"]),
                    f"{ktp['cpu_ms'] / tp['cpu_ms']:.2f}",
                ]
            table.add_row(str(k1), *cells)
        console.print(table)
        for b, r in t["ratios"].items():
            console.print(
                f"  {b}: "
                + ", ".join(
                    f"{k} = {v['cpu']:.2f} (wall {v['wall']:.2f})"
                    for k, v in r.items()
                    if k != "ktp_over_tp"
                )
            )
        for b, s in t["slopes_ms_per_frame"].items():
            console.print(
                f"  {b} slopes (cpu ms per history frame): "
                + ", ".join(f"{k} = {v:.4f}" for k, v in s.items())
            )
    if "rows" in results:
        r = results["rows"]
        big = r["batch"]

        def cw(t: dict[str, float]) -> str:
            return f"{_f(t['cpu_ms'])} ({_f(t['wall_ms'])})"

        step = Table(
            title=f"TEX-Drive Table 4 rows, scale {r['scale']}: closed-loop planning "
            f"step at B=1 (median of {rep['light']}; ms, cpu (wall))"
        )
        for c in (
            "row",
            "KTP",
            "E-MoE",
            "encode",
            "temporal",
            "planner",
            "step",
            "agent act",
            "step / base",
            "agent / base",
        ):
            step.add_column(c, justify="left" if c in ("row", "KTP", "E-MoE") else "right")
        window = Table(
            title=f"TEX-Drive Table 4 rows, scale {r['scale']}: full window forward "
            f"and training step (B={big}: median of {rep['heavy']}; B=1: of "
            f"{rep['light']}); FPS = windows/s, cpu (wall)"
        )
        for c in (
            "row",
            "params",
            "frames/window",
            f"experts run B={big}",
            "FPS B=1",
            f"FPS B={big}",
            f"train step B={big} ms",
            "train / base",
        ):
            window.add_column(c, justify="left" if c == "row" else "right")
        for row, v in r["rows"].items():
            p, ratios = v["parts_b1"], r["ratios"][row]
            step.add_row(
                row,
                v["ktp"],
                v["emoe"],
                _f(p["encode"]["cpu_ms"]),
                _f(p["temporal"]["cpu_ms"]),
                _f(p["planner"]["cpu_ms"]),
                cw(v["step_b1"]),
                cw(v["agent_act_b1"]),
                f"{ratios['step_b1']['cpu']:.2f}",
                f"{ratios['agent_act_b1']['cpu']:.2f}",
            )
            experts = v["experts_run_big_batch"]
            window.add_row(
                row,
                str(v["params"]),
                str(v["frames_encoded_per_window"]),
                "-" if experts is None else str(experts),
                f"{_f(v['fps_b1']['cpu'])} ({_f(v['fps_b1']['wall'])})",
                f"{_f(v['fps_big']['cpu'])} ({_f(v['fps_big']['wall'])})",
                cw(v["train_step_big"]),
                f"{ratios['train_step_big']['cpu']:.2f}",
            )
        console.print(step)
        console.print(window)
        console.print(f"  ratios over {r['ratios_over']} (cpu)")
    if "batching" in results:
        from bench.batching import print_batching

        print_batching(results["batching"], console)


def run(
    sections: Sequence[str],
    repeats: int,
    heavy_repeats: int,
    warmup: int,
    rows: Sequence[str],
    batch: int,
    data: Path | None = None,
    hugepages: bool = False,
) -> dict[str, Any]:
    """The chosen sections with 1 torch thread (the caller's thread count restored);
    ``hugepages``: the batching section's paths with and without huge pages
    (:data:`bench.batching.HUGEPAGE_PATHS`)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    started = time.perf_counter()
    results: dict[str, Any] = {
        "torch_threads": 1,
        "torch": torch.__version__,
        "repeats": {"light": repeats, "heavy": heavy_repeats, "warmup": warmup},
    }
    try:
        if "emoe" in sections:
            results["emoe"] = bench_emoe(repeats, warmup, batches=(1, batch))
        if "temporal" in sections:
            results["temporal"] = bench_temporal(repeats, warmup, batches=(1, batch))
        if "rows" in sections:
            results["rows"] = bench_rows(repeats, heavy_repeats, warmup, rows, batch)
        if "batching" in sections:
            from bench.batching import HUGEPAGE_ENVS, HUGEPAGE_PATHS, bench_batching

            quick = heavy_repeats < 3
            results["batching"] = bench_batching(
                steps=2 if quick else 2 * heavy_repeats,
                warmup=1 if quick else 2,
                data=data,
                generated_episodes=2 if quick else 8,
                paths=HUGEPAGE_PATHS if hugepages else None,
                envs=HUGEPAGE_ENVS if hugepages else None,
            )
    finally:
        torch.set_num_threads(threads)
    results["total_wall_s"] = time.perf_counter() - started
    return results


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m bench.tex",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=100,
        help="timed calls per configuration for the small calls (batch-1 "
        "steps, planner, temporal); the large-batch window forward and "
        "training step get max(3, repeats // 5)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke check: 5 repeats (2 for the large batch), 1 warm-up call",
    )
    parser.add_argument(
        "--only", nargs="+", choices=SECTIONS, default=list(SECTIONS), help="sections to run"
    )
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        help="dataset for the batching section (default data/expert-small; "
        "generated test data when absent)",
    )
    parser.add_argument(
        "--rows",
        nargs="+",
        choices=list(ROWS),
        default=list(ROWS),
        help="Table 4 rows (the first is the ratios' baseline)",
    )
    parser.add_argument(
        "--batch",
        type=int,
        default=32,
        help="the large batch (windows per training step, scale small: 32)",
    )
    parser.add_argument(
        "--hugepages",
        action="store_true",
        help="batching: each path with THP_MEM_ALLOC_ENABLE=1 (huge pages, drivelab.hugepages) "
        "and 0 (the allocators' defaults), alternated in the same run",
    )
    parser.add_argument("--out", type=Path, default=Path("bench/tex.json"))
    args = parser.parse_args(argv)
    if args.batch < 1:
        parser.error(f"--batch must be >= 1, got {args.batch}")
    if args.quick:
        repeats, heavy, warmup = 5, 2, 1
    else:
        repeats, heavy, warmup = args.repeats, max(3, args.repeats // 5), 2
    if repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    results = run(
        args.only, repeats, heavy, warmup, args.rows, args.batch, args.data, args.hugepages
    )
    print_tables(results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2, ensure_ascii=False) + "\n")
    print(f"written {args.out} ({results['total_wall_s']:.0f} s)")
    return results


if __name__ == "__main__":
    main()
