"""``python -m bench.camera [--repeats R] [--scenarios a,b] [--steps S] [--out FILE]``: sensors.

Render time per frame of the three per-step images a recorder can make, on the same env
states of each suite scenario (after ``--steps`` control steps of a mild constant action):

* ``front``: :class:`drivelab.sim.camera.FrontCamera` at its defaults (64 x 64, 2x supersampled)
  and without supersampling (``front_ss1``);
* ``bev``: :class:`drivelab.sim.bev.BEVRasterizer` (6 x 64 x 64);
* ``topdown``: :meth:`drivelab.sim.record.StepRecorder.image` (highway-env's pygame render of
  the 128 x 128 screen, area-averaged to 64 x 64): the model's default image.

The three are timed round-robin in one loop (shared machines are noisy: read the ratios);
each number is the median over repeats in ms of wall time. Written to ``--out``
(bench/camera.json) and printed.

``--figure PATH`` instead draws docs/sensors.md's figure: for a few scenarios, the front
camera beside the top-down render and the BEV (its 6 channels in colour, :data:`BEV_RGB`),
all 64 x 64 shown at 3x: ``python -m bench.camera --figure docs/results/sensors/frames.png``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def bench_scenario(name: str, repeats: int, steps: int) -> dict[str, float]:
    from drivelab.sim.bev import BEVRasterizer
    from drivelab.sim.camera import FrontCamera
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import make_env

    env = make_env(name)
    try:
        env.reset(seed=0)
        for _ in range(steps):
            env.step(np.array([0.2, 0.0], np.float32))
        recorder = StepRecorder(image_size=64, bev=False)
        fns = {
            "front": FrontCamera(),
            "front_ss1": FrontCamera(supersample=1),
            "bev": BEVRasterizer(),
            "topdown": recorder.image,
        }
        times: dict[str, list[float]] = {k: [] for k in fns}
        for fn in fns.values():  # warm-up: geometry caches, pygame surfaces
            fn(env)
        order = list(fns)
        for r in range(repeats):
            for key in order if r % 2 == 0 else order[::-1]:
                t0 = time.perf_counter()
                fns[key](env)
                times[key].append((time.perf_counter() - t0) * 1e3)
    finally:
        env.close()
    return {k: round(statistics.median(v), 3) for k, v in times.items()}


#: colour of each BEV channel in the figure (painted in this order, later on top)
BEV_RGB = {
    "drivable": (70, 70, 76),
    "route": (60, 110, 170),
    "lane_lines": (235, 235, 225),
    "vehicles": (40, 120, 255),
    "ego": (60, 200, 80),
    "signal": (230, 40, 40),
}
#: (scenario, control steps before the frame) of the figure's rows
FIGURE_ROWS = (("overtake", 25), ("ramp_merge", 40), ("roundabout", 8), ("traffic_light", 33))


def bev_rgb(bev: np.ndarray) -> np.ndarray:
    """``uint8 [6, H, W]`` BEV -> ``uint8 [H, W, 3]`` (BEV_RGB; signal 128 = green)."""
    from drivelab.schema import BEV_CHANNELS

    out = np.full(bev.shape[1:] + (3,), 245, np.uint8)
    for name, colour in BEV_RGB.items():
        ch = bev[BEV_CHANNELS.index(name)]
        if name == "signal":
            out[ch == 255] = colour
            out[ch == 128] = (40, 200, 70)
        elif name == "lane_lines":
            out[ch == 255] = colour
            out[ch == 128] = (170, 170, 160)
        else:
            out[ch > 0] = colour
    return out


def figure(path: Path, scale: int = 3) -> Path:
    """Front camera | top-down render | BEV for each of FIGURE_ROWS, as one PNG."""
    from PIL import Image, ImageDraw

    from drivelab.sim.bev import BEVRasterizer
    from drivelab.sim.camera import FrontCamera
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import make_env

    camera, bev, recorder = FrontCamera(), BEVRasterizer(), StepRecorder(image_size=64, bev=False)
    tiles = []
    for name, steps in FIGURE_ROWS:
        env = make_env(name)
        try:
            env.reset(seed=0)
            for _ in range(steps):
                env.step(np.array([0.2, 0.0], np.float32))
            row = [
                camera(env).transpose(1, 2, 0),
                recorder.image(env).transpose(1, 2, 0),
                bev_rgb(bev(env)),
            ]
        finally:
            env.close()
        tiles.append(row)
    side, pad, head = 64 * scale, 6, 18
    canvas = Image.new(
        "RGB", (3 * side + 4 * pad + 90, len(tiles) * (side + pad) + pad + head), "white"
    )
    draw = ImageDraw.Draw(canvas)
    for j, title in enumerate(("front camera", "top-down render", "BEV (6 channels)")):
        draw.text((90 + pad + j * (side + pad), 3), title, fill="black")
    for i, ((name, _), row) in enumerate(zip(FIGURE_ROWS, tiles, strict=True)):
        y = head + pad + i * (side + pad)
        draw.text((4, y + side // 2 - 6), name, fill="black")
        for j, tile in enumerate(row):
            img = Image.fromarray(tile).resize((side, side), Image.Resampling.NEAREST)
            canvas.paste(img, (90 + pad + j * (side + pad), y))
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    from drivelab.sim.suite import suite_names

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--steps", type=int, default=20, help="control steps before timing")
    parser.add_argument("--scenarios", default=",".join(suite_names()))
    parser.add_argument("--out", type=Path, default=Path("bench/camera.json"))
    parser.add_argument("--figure", type=Path, help="draw the docs figure to this PNG instead")
    args = parser.parse_args(argv)
    if args.figure:
        print(f"wrote {figure(args.figure)}")
        return {"figure": str(args.figure)}
    rows = {
        name: bench_scenario(name, args.repeats, args.steps) for name in args.scenarios.split(",")
    }
    keys = list(next(iter(rows.values())))
    overall = {k: round(statistics.median(r[k] for r in rows.values()), 3) for k in keys}
    result = {
        "unit": "ms per frame (median over repeats; overall: median over scenarios)",
        "repeats": args.repeats,
        "per_scenario": rows,
        "overall": overall,
    }
    print(f"{'scenario':<16}" + "".join(f"{k:>11}" for k in keys))
    for name, row in {**rows, "overall": overall}.items():
        print(f"{name:<16}" + "".join(f"{row[k]:>11.2f}" for k in keys))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
