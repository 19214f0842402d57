"""``python -m drivelab_byol.figures --ckpt RUN/checkpoints/last.ckpt --out FIG.png
[--frames 4] [--data DIR]``: BYOL-Drive's Fig. 6 for a trained row.

For a few validation frames (evenly spaced over the val chunks, each its chunk's last real
frame, so the state h_t has seen the chunk's warm-up), three columns: the front-camera
input, the BEV ground truth over the crop the state covers (``byol_bev``'s ``labels()``)
and the predicted BEV (sigmoid of ``byol_bev``'s ``logits(s_t, h_t)``, eval mode: s_t = μ_t).
Channels are painted in order, each blended in by its value (a probability for the
prediction): drivable grey, lane lines white, vehicles blue, signal red (ego green, route
yellow where a head learns them), on black. Row 0 of a BEV is the farthest ahead, so the
ego sits at the bottom centre. Only rows trained with L_BeV have the head to draw.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drivelab.errors import CompositionError, DrivelabError
from drivelab_byol.probe import _collate, _Frames, chunk_indices, load_module, open_source

#: RGB (0-1) of each BEV channel (drivelab.schema.BEV_CHANNELS)
COLOURS = {
    "drivable": (0.45, 0.45, 0.45),
    "lane_lines": (1.0, 1.0, 1.0),
    "vehicles": (0.15, 0.4, 1.0),
    "ego": (0.2, 0.85, 0.3),
    "route": (0.95, 0.85, 0.2),
    "signal": (1.0, 0.15, 0.15),
}
LABELS = {
    "drivable": "drivable",
    "lane_lines": "lane lines",
    "vehicles": "vehicles",
    "ego": "ego",
    "route": "route",
    "signal": "signal",
}


def colour_bev(maps: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """``[C,H,W]`` values in [0, 1] (labels or probabilities) -> an RGB image ``[H,W,3]``:
    each channel blended over the previous ones by its value."""
    maps = np.clip(np.asarray(maps, dtype=np.float64), 0.0, 1.0)
    rgb = np.zeros((*maps.shape[1:], 3))
    for value, name in zip(maps, names, strict=True):
        rgb = rgb * (1.0 - value[..., None]) + np.asarray(COLOURS[name]) * value[..., None]
    return rgb


def plot_fig6(
    images: np.ndarray,
    truth: np.ndarray,
    pred: np.ndarray,
    names: Sequence[str],
    out: str | Path,
    title: str | None = None,
) -> Path:
    """Write the figure: ``images [N,3,H,W]`` uint8 (camera frames), ``truth`` and ``pred``
    ``[N,C,h,w]`` in [0, 1] (the BEV channels ``names``); one row per frame."""
    # local: the Agg backend is chosen before pyplot loads, and matplotlib only when a
    # figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    images, truth, pred = np.asarray(images), np.asarray(truth), np.asarray(pred)
    n = len(images)
    if not n or len(truth) != n or len(pred) != n:
        raise ValueError(
            f"plot_fig6 needs N >= 1 frames of each: {len(images)}, {len(truth)}, {len(pred)}"
        )
    unknown = [c for c in names if c not in COLOURS]
    if unknown:
        raise ValueError(f"no colour for BEV channels {unknown}; known: {list(COLOURS)}")
    fig, axes = plt.subplots(n, 3, figsize=(7.5, 2.5 * n + 0.6), squeeze=False)
    heads = ("front camera (input)", "BEV ground truth", "predicted BEV")
    for i in range(n):
        panels = (
            np.transpose(images[i], (1, 2, 0)),
            colour_bev(truth[i], names),
            colour_bev(pred[i], names),
        )
        for j, panel in enumerate(panels):
            ax = axes[i, j]
            ax.imshow(panel, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(heads[j], fontsize=9)
    handles = [Patch(facecolor=COLOURS[c], edgecolor="black", label=LABELS[c]) for c in names]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97 if title else 1))
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def bev_head(module: Any) -> Any:
    """The ``byol_bev`` loss module of an ImitationModule, or a CompositionError."""
    names = list(module.losses.names)
    if "byol_bev" not in names:
        raise CompositionError(
            f"Fig. 6 draws the predicted BEV of the byol_bev head, but this checkpoint was "
            f"trained with losses {names} (no L_BeV): use a row trained with L_BeV "
            f"(experiment=byol_table4/bev or byol_table4/full)."
        )
    return module.losses.losses[names.index("byol_bev")]


def frame_arrays(
    module: Any, batch: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """One chunk batch -> each chunk's last real frame: camera images, BEV labels and
    predicted probabilities (:func:`plot_fig6`'s arrays) and the channel names."""
    head = bev_head(module)
    model = module.model.eval()
    chunk = batch["chunk"]
    last = chunk["mask"].sum(1) - 1  # [C]
    rows = torch.arange(len(last))
    with torch.no_grad():
        info = model.forward_recurrent(batch)["temporal"]
        sample, hidden = info["sample"][rows, last], info["hidden"][rows, last]
        prob = torch.sigmoid(head.logits(sample, hidden))
        truth = head.labels(chunk["bev"][rows, last])
    images = chunk["image"][rows, last]
    if images.dtype != torch.uint8:
        images = (images.clamp(0, 1) * 255).to(torch.uint8)
    return images.numpy(), truth.numpy(), prob.numpy(), list(head.names)


def figure(
    ckpt: str | Path,
    out: str | Path,
    frames: int = 4,
    data: str | Path | None = None,
    length: int = 16,
) -> Path:
    """Fig. 6 of one checkpoint (module docstring) on ``frames`` val frames."""
    module = load_module(ckpt)
    bev_head(module)  # the clear error before any data is opened
    source = open_source(module, ckpt, data, bev=True)
    chunks = source.chunks("val", length=length)
    items = _Frames(chunks, chunk_indices(len(chunks), frames))
    batch = _collate([items[i] for i in range(len(items))])
    images, truth, prob, names = frame_arrays(module, batch)
    return plot_fig6(
        images, truth, prob, names, out, title=f"{Path(ckpt).resolve().parent.parent.name}"
    )


def main(argv: Iterable[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab_byol.figures",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--ckpt", type=Path, required=True, help="RUN/checkpoints/last.ckpt")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--frames", type=int, default=4, help="validation frames (rows)")
    parser.add_argument("--data", type=Path, default=None, help="dataset root (default: the run's)")
    args = parser.parse_args(None if argv is None else list(argv))
    try:
        if args.frames < 1:
            raise DrivelabError(f"--frames={args.frames} must be >= 1.")
        path = figure(args.ckpt, args.out, args.frames, args.data)
    except DrivelabError as exc:
        print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
        return 2
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
