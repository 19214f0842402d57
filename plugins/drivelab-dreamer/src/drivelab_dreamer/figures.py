"""Think2Drive's figures from trained Dreamer runs (docs/results-think2drive.md).

- ``python -m drivelab_dreamer.figures imagine --ckpt RUN/checkpoints/last.ckpt --out
  results/think2drive/fig2.png``: Fig. 2. The policy drives its scenarios until it has one
  success and one failure; for each, the world model observes the first ``context`` (5) real
  frames, then imagines the rest of the 50 steps from the prior under the actions the policy
  really took (open loop, as DreamerV3's video predictions), decoded to BEV masks, drawn
  beside the real frames every 5 steps. After a real episode ends its frames stay blank.
- ``python -m drivelab_dreamer.figures bricks --runs outputs/sweeps/think2drive_bricks-small
  --out results/think2drive/bricks.png``: Fig. 3. The training success rate (the progress
  bar's running mean over the last episodes, ``rl/episode_success`` of each job's CSV log)
  against env steps, one curve per job (one per brick removed, and all bricks), and the CSV
  of the curves beside the PNG.
- ``python -m drivelab_dreamer.figures steps --table results/think2drive/steps.csv --out
  results/think2drive/steps.png``: the equal-experience study (sweeps/think2drive_steps.yaml,
  ``make dreamer-steps``). DS against the env steps each budget's jobs collected (the mean
  over seeds, ``env_steps_mean``), one line per algorithm (the table's ``algorithm``), the 95%
  t interval over seeds as a band (``ds_ci_low``, ``ds_ci_high``; none where one seed ran).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from drivelab.errors import CompositionError, DataError, DrivelabError
from drivelab.rl.envs import DrivingEnv

#: RGB of the BEV's channels when drawn (drivelab.rl.observation: static 4, then per frame
#: vehicles and signal); later channels paint over earlier ones
COLOURS = {
    "drivable": (0.35, 0.35, 0.35),
    "route": (0.45, 0.45, 0.6),
    "lane_lines": (0.9, 0.9, 0.9),
    "vehicles": (0.2, 0.45, 1.0),
    "signal": (1.0, 0.2, 0.2),
    "ego": (0.2, 0.9, 0.3),
}
STATIC = ("drivable", "lane_lines", "ego", "route")


def to_rgb(bev: np.ndarray, history: int) -> np.ndarray:
    """``[4 + 2T, H, W]`` masks in [0, 1] -> ``[H, W, 3]``: the static channels and the
    current frame's vehicles and signal."""
    chans = {name: bev[i] for i, name in enumerate(STATIC)}
    chans["vehicles"] = bev[4 + 2 * (history - 1)]
    chans["signal"] = bev[4 + 2 * (history - 1) + 1]
    img = np.zeros((*bev.shape[1:], 3))
    for name in ("drivable", "route", "lane_lines", "vehicles", "signal", "ego"):
        a = np.clip(chans[name], 0.0, 1.0)[..., None]
        img = img * (1 - a) + np.asarray(COLOURS[name]) * a
    return img


def record_episode(module: Any, scenario: str, seed: int, steps: int) -> dict[str, Any]:
    """Drive one episode (at most ``steps`` decisions) with the policy (deterministic): BEV
    frames, the one-hot actions taken, the embeddings, and the outcome."""
    rl = module.rl
    env = DrivingEnv(
        [scenario],
        int(rl["action_repeat"]),
        module.neighbours,
        rl.get("env_overrides") or {},
        rl.get("state"),
        rl.get("reward"),
    )
    planner = module.planner
    obs, _ = env.reset(seed=seed)
    state, first = planner.initial_state(1), torch.ones(1, dtype=torch.bool)
    frames, embeds, actions, info, done = [], [], [], {}, False
    with torch.inference_mode():
        for _ in range(steps):
            t = {k: v[None] for k, v in module._tensors(obs).items()}
            context, goal, ego = module.features(t)
            act, state = planner.act_step(context, goal, ego, state, first, True)
            first = torch.zeros(1, dtype=torch.bool)
            frames.append(np.asarray(obs["bev"], np.float32) / 255.0)
            embeds.append(context[0, 0])
            actions.append(state["a"][0])
            if done:
                break
            obs, _, term, trunc, info = env.step(act[0].numpy())
            done = bool(term or trunc)
    env.close()
    return {
        "frames": frames,
        "embeds": torch.stack(embeds),
        "actions": torch.stack(actions),
        "success": bool(info.get("success")),
        "scenario": scenario,
        "seed": seed,
    }


def imagine_frames(module: Any, ep: dict[str, Any], context: int, steps: int) -> list[np.ndarray]:
    """The world model's decoded BEV: posterior over the first ``context`` frames, then the
    prior under the episode's own actions (the last action repeated past its end)."""
    planner = module.planner
    rssm = planner.rssm
    n = len(ep["actions"])
    acts = [ep["actions"][min(i, n - 1)] for i in range(steps)]
    with torch.inference_mode():
        prev = torch.zeros_like(acts[0])
        first = torch.zeros(1, context, dtype=torch.bool)
        first[:, 0] = True
        a_prev = torch.stack([prev] + acts[: context - 1])[None]
        roll = rssm.observe(ep["embeds"][None, :context], a_prev, first)
        h, z = roll["h"][:, -1], roll["z"][:, -1]
        out = [torch.sigmoid(planner.heads.bev(torch.cat([roll["h"][0], roll["z"][0]], -1)))]
        feats = []
        for i in range(context, steps):
            h, z = rssm.imagine_step(h, z, acts[i - 1][None])
            feats.append(torch.cat([h, z], -1))
        out.append(torch.sigmoid(planner.heads.bev(torch.cat(feats))))
    return list(torch.cat(out).numpy())


def figure_imagine(
    ckpt: str, out: Path, context: int, steps: int, every: int, tries: int, max_steps: int = 600
) -> Path:
    """Fig. 2 (module docstring): whole episodes are driven (up to ``max_steps`` decisions) so
    their outcome is known; the first ``steps`` + 1 frames are drawn."""
    # local: the Agg backend is chosen before pyplot loads, and matplotlib only when a
    # figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # local (import cost): Lightning takes seconds; `--help` and the bricks figure do not
    # pay for it
    from drivelab.training.checkpoint import load_model

    torch.set_num_threads(1)
    module = load_model(ckpt)
    if getattr(module.planner, "heads", None) is None or module.planner.heads.bev is None:
        raise CompositionError(f"{ckpt} is not a Dreamer checkpoint with a BEV decoder.")
    history = int(module.rl["state"]["bev"].get("history", 4))
    found: dict[bool, dict[str, Any]] = {}
    for k in range(tries):
        scenario = module.rl["scenarios"][k % len(module.rl["scenarios"])]
        ep = record_episode(module, scenario, 10_000 + k, max_steps)
        found.setdefault(ep["success"], ep)
        if len(found) == 2:
            break
    cols = list(range(0, steps + 1, every))
    rows = [(ok, ep) for ok, ep in sorted(found.items(), reverse=True)]
    fig, axes = plt.subplots(2 * len(rows), len(cols), figsize=(1.2 * len(cols), 2.6 * len(rows)))
    axes = np.atleast_2d(axes)
    for r, (ok, ep) in enumerate(rows):
        pred = imagine_frames(module, ep, context, steps + 1)
        blank = np.zeros_like(ep["frames"][0])
        for c, t in enumerate(cols):
            real = ep["frames"][t] if t < len(ep["frames"]) else blank
            for k, (img, tag) in enumerate(((real, "real"), (pred[t], "imagined"))):
                ax = axes[2 * r + k, c]
                ax.imshow(to_rgb(img, history), interpolation="nearest")
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    label = "success" if ok else "failure"
                    ax.set_ylabel(f"{label}\n{tag}\n{ep['scenario']}", fontsize=6)
                if r == 0 and k == 0:
                    ax.set_title(f"T={t}", fontsize=7)
    fig.suptitle(
        f"World model imagination from {context} real frames (Think2Drive Fig. 2)", fontsize=8
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130, bbox_inches="tight")
    plt.close(fig)
    meta = {
        "ckpt": str(ckpt),
        "context": context,
        "steps": steps,
        "episodes": {
            ("success" if ok else "failure"): {
                "scenario": ep["scenario"],
                "seed": ep["seed"],
                "length": len(ep["frames"]),
            }
            for ok, ep in rows
        },
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    return out


def bricks_curves(runs: Path) -> Any:
    """One row per (job, logged step): env steps and the running training success rate."""
    frames = []
    for csv in sorted(runs.rglob("csv/metrics.csv")):
        job = csv.parent.parent
        df = pd.read_csv(csv)
        if "rl/episode_success" not in df:
            continue
        df = df[["rl/env_steps", "rl/episode_success"]].dropna()
        df.columns = ["env_steps", "success_rate"]
        df.insert(0, "job", str(job.relative_to(runs)))
        frames.append(df)
    if not frames:
        raise DataError(f"no job under {runs} has a csv/metrics.csv with rl/episode_success yet.")
    return pd.concat(frames, ignore_index=True)


def figure_bricks(runs: Path, out: Path) -> Path:
    # local: the Agg backend is chosen before pyplot loads, and matplotlib only when a
    # figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = bricks_curves(runs)
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out.with_suffix(".csv"), index=False)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for job, part in df.groupby("job", sort=True):
        ax.plot(part["env_steps"], part["success_rate"], label=job, lw=1.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (running mean)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Bricks ablation (Think2Drive Fig. 3)", fontsize=9)
    ax.legend(fontsize=6)
    fig.savefig(out, dpi=140, bbox_inches="tight")
    plt.close(fig)
    return out


#: the columns of the report table the steps figure reads (sweeps/think2drive_steps.yaml)
STEPS_COLUMNS = ("algorithm", "env_steps_mean", "ds_mean", "ds_ci_low", "ds_ci_high")


def steps_curves(table: Path) -> Any:
    """The report table ``table`` (its CSV) as the figure's points: per algorithm, its rows
    sorted by env steps, those without a finished job left out."""
    if not table.is_file():
        raise DataError(
            f"no table at {table}: run the report first (python -m drivelab.report "
            f"sweeps/think2drive_steps.yaml --scale SCALE)."
        )
    df = pd.read_csv(table)
    missing = [c for c in STEPS_COLUMNS if c not in df]
    if missing:
        raise DataError(
            f"{table} lacks the columns {missing}: it is not the report table of "
            f"sweeps/think2drive_steps.yaml (steps.csv)."
        )
    df = df.dropna(subset=["env_steps_mean", "ds_mean"])
    if df.empty:
        raise DataError(f"{table} has no row with a finished job yet.")
    return df.sort_values(["algorithm", "env_steps_mean"], kind="stable").reset_index(drop=True)


def figure_steps(table: Path, out: Path) -> Path:
    """DS against env steps, one line per algorithm with its 95% t interval as a band."""
    # local: the Agg backend is chosen before pyplot loads, as in figure_bricks
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = steps_curves(table)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for i, (algorithm, part) in enumerate(df.groupby("algorithm", sort=True)):
        style = ("o-", "s-", "^-", "D-")[i % 4]
        x = part["env_steps_mean"].to_numpy(float)
        (line,) = ax.plot(x, part["ds_mean"], style, label=str(algorithm), lw=1.4)
        band = part[["ds_ci_low", "ds_ci_high"]].notna().all(axis=1).to_numpy()
        if band.any():
            ax.fill_between(
                x[band],
                part["ds_ci_low"].to_numpy(float)[band],
                part["ds_ci_high"].to_numpy(float)[band],
                color=line.get_color(),
                alpha=0.2,
                lw=0,
            )
    ax.set_xlabel("env steps (mean over seeds)")
    ax.set_ylabel("Driving Score (mean, 95% CI over seeds)")
    ax.set_title("Think2Drive at equal experience: Dreamer vs model-free SAC", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(out, dpi=140, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    im = sub.add_parser("imagine", help="Fig. 2: imagined BEV beside the real frames")
    im.add_argument("--ckpt", required=True)
    im.add_argument("--out", default="results/think2drive/fig2.png")
    im.add_argument("--context", type=int, default=5)
    im.add_argument("--steps", type=int, default=50)
    im.add_argument("--every", type=int, default=5)
    im.add_argument(
        "--tries", type=int, default=20, help="episodes to find a success and a failure"
    )
    br = sub.add_parser("bricks", help="Fig. 3: training success against env steps per job")
    br.add_argument("--runs", required=True)
    br.add_argument("--out", default="results/think2drive/bricks.png")
    st = sub.add_parser("steps", help="DS against env steps per algorithm (make dreamer-steps)")
    st.add_argument("--table", default="results/think2drive/steps.csv")
    st.add_argument("--out", default="results/think2drive/steps.png")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "imagine":
            out = figure_imagine(
                args.ckpt, Path(args.out), args.context, args.steps, args.every, args.tries
            )
        elif args.cmd == "steps":
            out = figure_steps(Path(args.table), Path(args.out))
        else:
            out = figure_bricks(Path(args.runs), Path(args.out))
    except DrivelabError as exc:
        print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
        return 2
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
