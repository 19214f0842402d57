"""``python -m drivelab.eval.probes [--ckpt PATH] [--data DIR]``: the copycat probe.

Why behaviour-cloned models drift out of their lane in drivelab's closed loop (measured in
``docs/results.md``): in expert driving a lateral offset from the lane centre almost always
means "a lane change is under way", so the label continues it. A model that reads the
offset (or the lane-relative heading or steering) learns to continue its own drift.

- ``--data DIR``: mean label y at 0.5 s and 2 s per bin of the logged lateral offset, over
  training windows of the dataset (same sign as the offset = lane changes dominate).
- ``--ckpt PATH``: the checkpoint's mean predicted y at 2 s on lane-keeping windows
  (|offset| < 2 cm, |label y| < 0.3 m) when only the ego vector's offset is replaced by
  each probe value. A positive slope is the copycat feedback; a checkpoint trained with
  ``data.spec.ego_inputs`` without ``lateral_offset`` cannot read it (slope 0).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
import torch

from drivelab.data.episodes import EpisodeSource
from drivelab.data.manifest import Manifest
from drivelab.schema import EGO_FIELDS, EGO_SCALE
from drivelab.training.checkpoint import load_model

OFFSETS = (-0.5, -0.2, 0.0, 0.2, 0.5)
BINS = (-9.0, -1.0, -0.3, -0.05, 0.05, 0.3, 1.0, 9.0)


def _windows(root: str, spec: dict, n: int, seed: int = 0) -> list[dict]:
    ds = EpisodeSource(root, spec, verify="none").dataset("train")
    picks = np.random.default_rng(seed).choice(len(ds), min(n, len(ds)), replace=False)
    return [ds[int(i)] for i in picks]


def label_bins(root: str, n: int = 3000) -> list[dict]:
    """Per offset bin: count, mean label y at 0.5 s and at 2 s (metres, + = left)."""
    spec = dict(
        image_channels=3,
        image_size=64,
        ego_dim=5,
        goal_dim=5,
        horizon=4,
        history=0,
        stride=5,
        ego_inputs=EGO_FIELDS,
    )
    try:
        ws = _windows(root, spec, n)
    except Exception:  # noqa: BLE001 - another image size: read it from the manifest
        spec["image_size"] = tuple(Manifest.load(root).image_size)
        ws = _windows(root, spec, n)
    off = np.array([float(w["ego"][4]) for w in ws])  # scale 1.0: metres
    y1 = np.array([float(w["waypoints"][0, 1]) for w in ws])
    y4 = np.array([float(w["waypoints"][-1, 1]) for w in ws])
    rows = []
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        m = (off >= lo) & (off < hi)
        rows.append(
            {
                "offset_from": lo,
                "offset_to": hi,
                "windows": int(m.sum()),
                "y_0.5s": float(y1[m].mean()) if m.any() else float("nan"),
                "y_2s": float(y4[m].mean()) if m.any() else float("nan"),
            }
        )
    return rows


@torch.no_grad()
def copycat(ckpt: str, root: str, n: int = 400) -> list[tuple[float, float]]:
    """(probe offset, mean predicted y at the last waypoint) on lane-keeping windows."""
    module = load_model(ckpt).eval()
    spec = dict(module.hparams["spec"])
    ws = [
        w
        for w in _windows(root, spec, n)
        if abs(float(w["ego"][4]) * EGO_SCALE[4]) < 0.02 and abs(float(w["waypoints"][-1, 1])) < 0.3
    ]
    ws = ws[:64]
    batch = {k: torch.stack([w[k] for w in ws]) for k in ws[0] if torch.is_tensor(ws[0][k])}
    seen = "lateral_offset" in tuple(spec.get("ego_inputs", ("lateral_offset",)))
    out = []
    for value in OFFSETS:
        b = {k: v.clone() for k, v in batch.items()}
        b["ego"][:, 4] = value / EGO_SCALE[4] if seen else 0.0
        out.append((value, float(module.model(b)["waypoints"][:, -1, 1].mean())))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab.eval.probes",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--data", default="data/expert-small", help="expert dataset root")
    parser.add_argument("--ckpt", default=None, help="a checkpoint to probe")
    args = parser.parse_args(argv)
    print(f"label y vs logged lateral offset ({args.data}, 3000 random train windows):")
    print("| offset (m) | windows | label y at 0.5 s | label y at 2 s |")
    print("|---|---|---|---|")
    for r in label_bins(args.data):
        print(
            f"| [{r['offset_from']:+.2f}, {r['offset_to']:+.2f}) | {r['windows']} "
            f"| {r['y_0.5s']:+.2f} | {r['y_2s']:+.2f} |"
        )
    if args.ckpt:
        print(f"\ncopycat probe, {args.ckpt}: ego offset -> mean predicted y at 2 s")
        for value, y in copycat(args.ckpt, args.data):
            print(f"  offset {value:+.1f} m -> y {y:+.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
