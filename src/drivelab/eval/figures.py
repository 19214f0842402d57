"""TEX-Drive Fig. 4: expert routing over time with behavioural phases, and KTP's key frames.

For one evaluated episode (``<job>/eval/extras/<episode>.npz``) the heatmap shows the
routing probabilities R_t (Eq. 4) of every expert at each planning step; the phases come
from the logged ego motion (Sec. 4.4 splits sequences by the ground-truth trajectory):
*turning* where |yaw rate| > ``turn_rate`` rad/s, *braking* where the speed falls faster than
``brake_decel`` m/s^2, *straight* otherwise (both thresholds are YAML arguments of the
study's ``routing_figures`` section). Below it, which of the K1 history slots KTP selected
at each planning step (slot K1 = the most recent frame).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch

from drivelab.files import read_npz
from drivelab.schema import CONTROL_DT

PHASES = ("straight", "turning", "braking")
PHASE_COLOURS = {"straight": "#d9d9d9", "turning": "#fdae61", "braking": "#d7191c"}


def behaviour_phases(
    motion: np.ndarray, turn_rate: float = 0.15, brake_decel: float = 1.0, smooth: int = 5
) -> np.ndarray:
    """Per-step phase index into :data:`PHASES` from ``motion [T, >=4]`` (x, y, heading, speed).

    Yaw rate and deceleration are finite differences at 10 Hz, smoothed by a centred moving
    average over ``smooth`` steps; braking wins over turning where both hold.
    """
    motion = np.asarray(motion, np.float64)
    if len(motion) < 2:
        return np.zeros(len(motion), int)
    heading = np.unwrap(motion[:, 2])
    yaw = np.gradient(heading) / CONTROL_DT
    accel = np.gradient(motion[:, 3]) / CONTROL_DT
    if smooth > 1:
        kernel = np.ones(smooth) / smooth
        yaw = np.convolve(yaw, kernel, mode="same")
        accel = np.convolve(accel, kernel, mode="same")
    phase = np.zeros(len(motion), int)
    phase[np.abs(yaw) > turn_rate] = 1
    phase[accel < -brake_decel] = 2
    return phase


def episode_arrays(job_dir: str | Path, episode: str) -> dict[str, np.ndarray] | None:
    path = Path(job_dir) / "eval" / "extras" / f"{episode}.npz"
    if not path.is_file():
        return None
    return read_npz(
        path, "The planner extras", "run the job's evaluation again (it rewrites them)."
    )


def plot_episode(
    arrays: dict[str, np.ndarray],
    title: str,
    path: Path,
    turn_rate: float = 0.15,
    brake_decel: float = 1.0,
) -> None:
    """Heatmap of R_t over planning steps, phase bands, and KTP's selected slots."""
    matplotlib.use("Agg")

    planned = np.asarray(
        arrays.get("planned", np.ones(len(arrays["planner__routing"]))), bool
    ).reshape(-1)
    routing = np.asarray(arrays["planner__routing"])[planned]
    steps = np.flatnonzero(planned)
    phases = behaviour_phases(arrays["ego_motion"], turn_rate, brake_decel)[steps]
    selected = arrays.get("temporal__selected")
    rows = 2 if selected is not None else 1
    fig, axes = plt.subplots(
        rows,
        1,
        figsize=(8, 2.2 + 1.6 * rows),
        sharex=True,
        squeeze=False,
        gridspec_kw={"height_ratios": [3, 2][:rows]},
        layout="constrained",
    )
    ax = axes[0, 0]
    # colours span this episode's range (the paper's "normalised" heatmap): a near-uniform
    # router would otherwise show as one flat colour; the colour bar gives the true values
    lo, hi = float(routing.min()), float(routing.max())
    im = ax.imshow(
        routing.T,
        aspect="auto",
        cmap="Blues",
        vmin=lo,
        vmax=max(hi, lo + 1e-3),
        extent=(-0.5, len(steps) - 0.5, routing.shape[1] - 0.5, -0.5),
    )
    ax.set_ylabel("expert")
    ax.set_yticks(range(routing.shape[1]))
    fig.colorbar(im, ax=list(axes[:, 0]), label="routing probability", pad=0.01)
    for a in axes[:, 0]:
        for i, ph in enumerate(phases):
            a.axvspan(i - 0.5, i + 0.5, ymin=0, ymax=0.04, color=PHASE_COLOURS[PHASES[ph]])
        for i in np.flatnonzero(np.diff(phases)) + 1:
            a.axvline(i - 0.5, color="k", lw=1, ls="--")
    ax.set_title(title)
    ax.legend(
        handles=[Patch(color=PHASE_COLOURS[p], label=p) for p in PHASES],
        loc="upper right",
        fontsize=7,
        ncols=3,
        framealpha=0.8,
    )
    if selected is not None:
        sel = np.asarray(selected)[planned]
        bx = axes[1, 0]
        for k in range(sel.shape[1]):
            bx.scatter(np.arange(len(sel)), sel[:, k] + 1, s=10, color="#2b83ba")
        bx.set_ylabel("KTP key frame\n(history slot)")
        bx.set_ylim(0.5, max(int(sel.max()) + 1.5, 2))
    axes[-1, 0].set_xlabel("planning step (2 Hz)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def routing_figures(
    results: list[dict[str, Any]], spec: dict[str, Any], folder: Path
) -> dict[str, Path]:
    """One PNG per (row, episode) of ``spec``: the job of that row with ``spec['seed']``."""
    written: dict[str, Path] = {}
    seed = int(spec.get("seed", 0))
    for row in spec["rows"]:
        jobs = [
            r
            for r in results
            if r.get("experiment") == row["experiment"] and int(r.get("seed", -1)) == seed
        ]
        if not jobs:
            continue
        for episode in spec["episodes"]:
            arrays = episode_arrays(jobs[0]["_dir"], episode)
            if arrays is None or "planner__routing" not in arrays:
                continue
            name = f"{row['label'].replace(' ', '').replace('+', '_')}-{episode}"
            path = folder / f"{name}.png"
            plot_episode(
                arrays,
                f"{row['label']}: {episode} (seed {seed})",
                path,
                float(spec.get("turn_rate", 0.15)),
                float(spec.get("brake_decel", 1.0)),
            )
            written[name] = path
    return written
