"""``python -m drivelab_tex.routing_probe --ckpt CKPT [--data DIR] [--split val]``: why an E-MoE
router is flat or collapsed, measured on the windows of a dataset split.

It runs the checkpoint's encoder, temporal module and E-MoE front (Eq. 3, pooling) on every
window of the split, then reports what Eq. 4 sees: the norms of Z~_t and of each memory row
M_i, of the projected query Z~_t W_q and keys M_i W_k, the spread of the scores s_t over the
experts (a small spread is a flat softmax), how often each expert is the top-1 (a flat
softmax can still hand every top-1 to two experts), the memories' pairwise cosines, and the
routing entropy the same scores would give at other temperatures tau (softmax(s_t / tau);
the top-1 shares do not depend on tau).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from drivelab.data.episodes import EpisodeSource
from drivelab.errors import DrivelabError
from drivelab_tex.emoe import ExperienceMoEPlanner

TAUS = (1.0, 0.5, 0.3, 0.1)


def probe(module: Any, loader: Any, taus: Sequence[float] = TAUS) -> dict[str, Any]:
    """The Eq. 4 statistics (module docstring) of ``module`` (an ImitationModule whose planner
    is E-MoE) over the batches of ``loader`` (window or chunk batches)."""
    model = module.model.eval()
    planner = model.planner
    if not isinstance(planner, ExperienceMoEPlanner):
        raise ValueError(
            f"the checkpoint's planner is {type(planner).__name__}, not E-MoE "
            f"(planner 'emoe'): nothing to probe."
        )
    zs = []
    with torch.no_grad():
        for batch in loader:
            if "chunk" in batch:
                current, history, _ = model.encode_chunks(batch)
            else:
                current, history = model.encode_window(batch)
            mask = batch["history_mask"][:, : history.shape[1]]
            context = model.temporal(current, history, mask).context
            zs.append(planner.modulate(context, batch["goal"], batch["ego"])[1])
        z = torch.cat(zs)
        memory = planner.memory
        q, k = planner.w_q(z), planner.w_k(memory)
        scores = q @ k.T / math.sqrt(planner.dim)  # s_t, Eq. 4
        n = memory.shape[0]
        top1 = torch.bincount(scores.argmax(dim=-1), minlength=n)
        unit = memory / memory.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        cos = (unit @ unit.T)[~torch.eye(n, dtype=torch.bool, device=unit.device)]
        entropy = {}
        for tau in taus:
            r = (scores / (tau * planner.temperature)).softmax(dim=-1)
            h = -(r * r.clamp_min(1e-12).log()).sum(dim=-1) / math.log(n)
            entropy[str(tau)] = float(h.mean())
    return {
        "windows": int(len(z)),
        "experts": int(n),
        "temperature": planner.temperature,
        "z_norm": float(z.norm(dim=-1).mean()),
        "memory_norms": [round(float(v), 3) for v in memory.norm(dim=-1)],
        "query_norm": float(q.norm(dim=-1).mean()),
        "key_norms": [round(float(v), 3) for v in k.norm(dim=-1)],
        "score_std_over_experts": float(scores.std(dim=1).mean()),
        "score_std_over_windows": float(scores.std(dim=0).mean()),
        "top1_share": [round(float(v), 4) for v in top1.float() / len(z)],
        "top1_experts": int((top1 >= 0.01 * len(z)).sum()),
        "memory_cos_mean": float(cos.mean()),
        "memory_cos_max": float(cos.max()),
        "entropy_at_tau": entropy,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab_tex.routing_probe",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--ckpt", type=Path, required=True, help="a drivelab checkpoint")
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        help="dataset root (default: the checkpoint's scale's data/expert-*)",
    )
    parser.add_argument("--split", default="val", choices=("train", "val"))
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(argv)
    # local (import cost): the DataModule and the checkpoint import Lightning (seconds);
    # `--help` does not pay for it
    from drivelab.data import DrivingDataModule
    from drivelab.training.checkpoint import load_model

    try:
        module = load_model(args.ckpt)
        spec = {**vars(module.spec)}
        root = args.data or Path("data") / "expert-small"
        dm = DrivingDataModule(EpisodeSource(root, spec), batch_size=64, batching="chunks")
        dm.setup()
        loader = dm._loader(args.split, shuffle=False)
        result = probe(module, loader)
    except (DrivelabError, ValueError) as exc:
        print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
