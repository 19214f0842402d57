"""Episode GIFs a person can read: the scene at a readable size, the plan, the route, the
status and the outcome (``eval/gifs/*.gif``, written by :mod:`drivelab.eval.rollout`).

A GIF frame every :data:`EVERY` control steps (real time at 10 Hz) shows highway-env's
top-down render of the episode, drawn by a viewer of its own at :data:`SCENE` px for
:data:`METRES` m (4 px/m, the model's 128-px camera at 2.5 px/m is untouched), centred on the
ego as the env's own render is. Points are projected with that viewer's world-to-pixel map
(``WorldSurface.pos2pix``: ``(world - origin) * scaling``, x right, y down), and drawn:

- the **route** (translucent cyan): the lanes the BEV's route channel marks
  (``route_lanes()``, else the ego's ``route``, else its lane) and the goal (a cyan square);
- the **plan** (magenta dots, joined from the ego): the waypoints the PID follows this step,
  a model agent's ``agent.waypoints`` (ego frame) or the waypoint oracle's plan;
- the **expert's** waypoints (orange rings) where they are known: the oracle's plan is the
  expert's shadow rollout; for ``agent=expert`` its own positions 0.5 ... 2 s later. A model
  agent's expert is not run: a shadow expert costs ~10 simulator steps per step;
- the stop lines (red or green bars) of scenarios with traffic lights.

Below the scene, a panel: the episode and agent, time, speed, command, route completion,
speed limit, the infractions so far (red once there is one), a legend, and on the last frame
(the state the episode ended in, held 2 s) the outcome and driving score. Planners with
extras add a strip, one row of cells per array (viridis, the row's own scale): E-MoE's
routing probabilities with the active experts outlined, KTP's frame scores with the selected
frames outlined, attention weights. Pillow draws it (already a dependency through
matplotlib and imageio); frames wait zlib-compressed, so a lockstep batch of GIF episodes
stays small in memory.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from drivelab.eval.metrics import episode_driving_score, episode_outcome
from drivelab.runs import write_atomic
from drivelab.schema import COMMANDS, SIM_HZ, WAYPOINT_STEPS
from drivelab.sim.record import check_render_driver

#: the square scene, px, and the metres it spans (4 px/m: a car is 20 x 8 px)
SCENE = 384
METRES = 96.0
#: control steps per GIF frame (2: 5 frames/s, shown at 200 ms = real time)
EVERY = 2
FINAL_MS = 2000  # how long the last frame (the outcome) is shown
PLAN = (255, 0, 255)
EXPERT = (255, 140, 0)
ROUTE = (0, 210, 255)
PANEL_BG = (24, 24, 28)
TEXT = (235, 235, 235)
DIM = (150, 150, 160)
BAD = (255, 90, 90)
GOOD = (110, 230, 110)
LINE_H = 16  # px per text line of the panel
ROW_H = 14  # px per extras row
MAX_ROWS = 3
MAX_CELLS = 64
#: extras rows first, with the integer array whose indices are outlined in them
PREFERRED_ROWS = (
    ("planner/routing", "planner/active"),
    ("temporal/scores", "temporal/selected"),
    ("temporal/frame_attention", None),
    ("planner/attention", None),
)


def _font(size: int) -> Any:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow < 10.1 or no FreeType: the fixed bitmap font
        return ImageFont.load_default()


def to_pixels(points: np.ndarray, origin: np.ndarray, scaling: float) -> np.ndarray:
    """World xy ``[..., 2]`` -> pixel (column, row) of a highway-env WorldSurface whose
    origin (world xy of pixel 0, 0) and scaling (px/m) are given."""
    return (np.asarray(points, np.float64) - np.asarray(origin, np.float64)) * float(scaling)


def extras_rows(extras: Mapping[str, Any]) -> list[tuple[str, np.ndarray, set[int]]]:
    """The strip's rows: (label, values, outlined cells), at most :data:`MAX_ROWS`; the
    :data:`PREFERRED_ROWS` first, then any other 1-D float array of 2 to MAX_CELLS values."""
    arrays = {k: np.asarray(v) for k, v in extras.items()}

    def row(key: str) -> np.ndarray | None:
        a = arrays.get(key)
        if (
            a is None
            or a.dtype.kind != "f"
            or not 1 < a.size <= MAX_CELLS
            or sum(d > 1 for d in a.shape) > 1
        ):
            return None
        return a.astype(np.float64).ravel()

    rows, used = [], set()
    for key, marks in PREFERRED_ROWS:
        values = row(key)
        if values is None:
            continue
        marked: set[int] = set()
        if marks in arrays and arrays[marks].dtype.kind in "iu":
            marked = {int(i) for i in arrays[marks].ravel() if 0 <= int(i) < values.size}
        rows.append((key, values, marked))
        used.add(key)
    for key in sorted(arrays):
        values = None if key in used else row(key)
        if values is not None:
            rows.append((key, values, set()))
    return rows[:MAX_ROWS]


def _route_points(u: Any, cache: dict[Any, np.ndarray]) -> list[np.ndarray]:
    """World polylines of the route lanes (the BEV's route channel's choice of lanes)."""
    network = u.road.network
    lanes: Any = u.route_lanes() if callable(getattr(u, "route_lanes", None)) else None
    if not lanes:
        lanes = getattr(u.vehicle, "route", None) or [u.vehicle.lane_index]
    out = []
    for item in lanes:
        if item is None:
            continue
        keys: list[Any] = []
        if isinstance(item, (tuple, list)):
            item = tuple(item)
            if len(item) == 3 and item[2] is None:  # any lane of this road
                keys = [
                    (item[0], item[1], i)
                    for i in range(len(network.graph.get(item[0], {}).get(item[1], [])))
                ]
            else:
                keys = [item]
        else:
            keys = [item]  # a lane object
        for key in keys:
            cache_key = key if isinstance(key, tuple) else id(key)
            if cache_key not in cache:
                try:
                    lane = network.get_lane(key) if isinstance(key, tuple) else key
                except (KeyError, IndexError):
                    continue
                s = np.append(np.arange(0.0, lane.length, 2.0), lane.length)
                cache[cache_key] = np.array([lane.position(v, 0.0) for v in s], np.float64)
            out.append(cache[cache_key])
    return out


@dataclass
class Frame:
    """What one GIF frame shows: the render and, in world coordinates, what to draw on it."""

    t: int  # control step
    image: np.ndarray  # [S, S, 3] uint8 render
    origin: np.ndarray  # world xy of pixel (0, 0)
    scaling: float  # px per metre
    ego: np.ndarray
    heading: float
    speed: float
    command: str
    status: dict[str, Any]
    plan: np.ndarray | None = None  # world [H, 2]
    expert: np.ndarray | None = None  # world [H, 2]
    route: list[np.ndarray] = field(default_factory=list)
    goal: np.ndarray | None = None
    signals: list[tuple[np.ndarray, float, str]] = field(default_factory=list)
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def pixels(self, points: np.ndarray) -> np.ndarray:
        return to_pixels(points, self.origin, self.scaling)


def agent_plans(
    agent: Any, ego: np.ndarray, heading: float
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(plan, expert) world waypoints of this step, right after ``agent.act``: a model agent's
    ``waypoints`` (ego frame) and no expert; the oracle's plan, which is the expert's."""
    kind = getattr(agent, "kind", "")
    if kind == "oracle" and getattr(agent, "plan", None) is not None:
        s = max(0, int(agent.since) - 1)  # act() has counted this step already
        idx = [
            min(s + WAYPOINT_STEPS * (k + 1) - 1, len(agent.plan) - 1)
            for k in range(int(agent.horizon))
        ]
        points = np.asarray(agent.plan, np.float64)[idx]
        return points, points
    waypoints = getattr(agent, "waypoints", None)
    if waypoints is None:
        return None, None
    c, s = np.cos(heading), np.sin(heading)  # ego (x fwd, y left) -> world (y down)
    return np.asarray(waypoints, np.float64) @ np.array([[c, s], [s, -c]]) + ego, None


class GifRecorder:
    """Captures one episode's GIF: :meth:`capture` every step (after the agent acted, before
    the env steps), :meth:`finish` once it ended, :meth:`write` with its summary."""

    def __init__(
        self,
        name: str,
        agent: str,
        horizon: int = 4,
        every: int = EVERY,
        scene: int = SCENE,
        metres: float = METRES,
    ):
        self.name, self.agent_kind = name, agent
        self.horizon, self.every = int(horizon), max(1, int(every))
        self.scene, self.scaling = int(scene), float(scene) / float(metres)
        self.viewer: Any = None
        self.track: list[np.ndarray] = []  # ego position at every step (agent=expert's future)
        self.pending: list[Frame] = []  # frames waiting for the future they show (expert)
        #: annotated frames, quantised to a palette (what the GIF stores) and zlib-compressed
        self.blobs: list[tuple[tuple[int, int], bytes, list[int]]] = []
        self.rows: int | None = None  # extras rows, fixed by the first frame
        self.last: Frame | None = None
        self._route_cache: dict[Any, np.ndarray] = {}

    # ------------------------------------------------------------------ capture

    def _render(self, u: Any) -> tuple[np.ndarray, np.ndarray, float]:
        if self.viewer is None:
            # local (import cost): highway-env's viewer loads pygame, about a second, and this
            # module is imported by every rollout worker (drivelab.eval.rollout), GIF or not
            from highway_env.envs.common.graphics import EnvViewer

            check_render_driver()
            self.viewer = EnvViewer(
                u,
                config={
                    **u.config,
                    "screen_width": self.scene,
                    "screen_height": self.scene,
                    "scaling": self.scaling,
                    "offscreen_rendering": True,
                },
            )
        self.viewer.display()
        surface = self.viewer.sim_surface
        return (
            np.ascontiguousarray(self.viewer.get_image()),
            np.array(surface.origin, np.float64),
            float(surface.scaling),
        )

    def snapshot(self, env: Any, agent: Any, t: int, info: Mapping[str, Any]) -> Frame:
        """Render the scene now and gather what to draw on it (the agent acted this step)."""
        u = env.unwrapped
        ego = u.vehicle
        image, origin, scaling = self._render(u)
        pos, heading = np.array(ego.position, np.float64), float(ego.heading)
        plan, expert = agent_plans(agent, pos, heading) if agent is not None else (None, None)
        try:
            command = COMMANDS[int(u.command())]
        except (AttributeError, IndexError, TypeError, ValueError):
            command = "-"
        goal = u.goal_position() if callable(getattr(u, "goal_position", None)) else None
        signals = [
            (np.asarray(s.position, np.float64), float(s.heading), str(s.state))
            for s in (u.signals() if callable(getattr(u, "signals", None)) else [])
        ]
        extras = {k: np.asarray(v) for k, v in (getattr(agent, "extras", None) or {}).items()}
        return Frame(
            t=t,
            image=image,
            origin=origin,
            scaling=scaling,
            ego=pos,
            heading=heading,
            speed=float(ego.speed),
            command=command,
            status=dict(info.get("drivelab", {})),
            plan=plan,
            expert=expert,
            route=_route_points(u, self._route_cache),
            goal=None if goal is None else np.asarray(goal, np.float64),
            signals=signals,
            extras=extras,
        )

    def capture(self, env: Any, agent: Any, t: int, info: Mapping[str, Any]) -> None:
        """Step ``t``: log the ego position; every ``every`` steps render and annotate."""
        self.track.append(np.array(env.unwrapped.vehicle.position, np.float64))
        if t % self.every:
            return
        frame = self.snapshot(env, agent, t, info)
        if self.rows is None:
            self.rows = len(extras_rows(frame.extras))
        self.pending.append(frame)
        self._flush(final=False)

    def finish(self, env: Any, agent: Any, t: int, info: Mapping[str, Any]) -> None:
        """The state the episode ended in (after its last step): the GIF's last frame."""
        self.track.append(np.array(env.unwrapped.vehicle.position, np.float64))
        self.last = self.snapshot(env, None, t, info)
        self._flush(final=True)
        self.viewer = None  # its pygame surfaces are not needed any more

    def _flush(self, final: bool) -> None:
        """Annotate and compress the frames whose future is known (all, at the end)."""
        reach = WAYPOINT_STEPS * self.horizon
        while self.pending:
            frame = self.pending[0]
            if self.agent_kind == "expert":  # its future positions are its waypoints
                if not final and frame.t + reach >= len(self.track):
                    return
                idx = [frame.t + WAYPOINT_STEPS * (k + 1) for k in range(self.horizon)]
                idx = [i for i in idx if i < len(self.track)]
                frame.expert = np.stack([self.track[i] for i in idx]) if idx else None
            self.pending.pop(0)
            self.blobs.append(_pack(draw(frame, self.name, self.agent_kind, self.rows or 0)))

    # ------------------------------------------------------------------ write

    def write(self, path: Path | str, summary: Mapping[str, Any]) -> None:
        """The GIF at ``path`` (atomically), its last frame with the outcome of ``summary``."""
        self._flush(final=True)
        blobs = list(self.blobs)
        if self.last is not None:
            outcome = (episode_outcome(summary), episode_driving_score(summary))
            blobs.append(
                _pack(draw(self.last, self.name, self.agent_kind, self.rows or 0, outcome))
            )
        if not blobs:
            return

        def images():
            for size, data, palette in blobs:
                image = Image.frombytes("P", size, zlib.decompress(data))
                image.putpalette(palette)
                yield image

        frames = images()
        first = next(frames)
        durations = [round(1000 * self.every / SIM_HZ)] * (len(blobs) - 1) + [FINAL_MS]
        write_atomic(
            Path(path),
            lambda fh: first.save(
                fh, format="GIF", save_all=True, append_images=frames, duration=durations, loop=0
            ),
            mode="wb",
        )
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(path, 0o666 & ~umask)  # a picture to share: not the temp file's 0600


def _pack(image: np.ndarray) -> tuple[tuple[int, int], bytes, list[int]]:
    """An RGB frame as a GIF frame: quantised to its own palette (Pillow's fast octree, ~6 ms
    at 384 px against ~30 ms for median cut; highway-env's flat colours need few entries),
    the indices zlib-compressed."""
    quantised = Image.fromarray(image).quantize(method=Image.Quantize.FASTOCTREE)
    return quantised.size, zlib.compress(quantised.tobytes(), 1), quantised.getpalette()


def draw(
    frame: Frame, name: str, agent: str, rows: int, outcome: tuple[str, float] | None = None
) -> np.ndarray:
    """One annotated frame ``[S + panel, S, 3]``: route, stop lines, expert and plan on the
    scene, the status panel (and extras strip) below it."""
    scene = Image.fromarray(frame.image).convert("RGBA")
    width, height = scene.size
    overlay = Image.new("RGBA", scene.size, (0, 0, 0, 0))
    d = ImageDraw.Draw(overlay)
    band = max(3, round(1.2 * frame.scaling))
    for line in frame.route:
        px = frame.pixels(line)
        inside = ((px > -50) & (px < max(width, height) + 50)).all(axis=1)
        if inside.sum() >= 2:
            d.line([tuple(p) for p in px[inside]], fill=(*ROUTE, 110), width=band)
    scene = Image.alpha_composite(scene, overlay).convert("RGB")
    d = ImageDraw.Draw(scene)
    if frame.goal is not None:
        gx, gy = frame.pixels(frame.goal)
        d.rectangle([gx - 5, gy - 5, gx + 5, gy + 5], outline=ROUTE, width=2)
    for pos, heading, state in frame.signals:
        normal = np.array([-np.sin(heading), np.cos(heading)]) * 1.8  # half a lane across
        ends = frame.pixels(np.stack([pos - normal, pos + normal]))
        d.line([tuple(p) for p in ends], fill=BAD if state == "red" else GOOD, width=4)
    if frame.expert is not None:
        for x, y in frame.pixels(frame.expert):
            d.ellipse([x - 6, y - 6, x + 6, y + 6], outline=EXPERT, width=2)
    if frame.plan is not None:
        px = frame.pixels(np.vstack([frame.ego[None], frame.plan]))
        d.line([tuple(p) for p in px], fill=PLAN, width=2)
        for x, y in px[1:]:
            d.ellipse([x - 3.5, y - 3.5, x + 3.5, y + 3.5], fill=PLAN)
    panel = _panel(frame, name, agent, rows, width, outcome)
    return np.concatenate([np.asarray(scene), panel], axis=0)


def _panel(
    frame: Frame, name: str, agent: str, rows: int, width: int, outcome: tuple[str, float] | None
) -> np.ndarray:
    """The status lines and the extras strip under the scene."""
    strip = extras_rows(frame.extras)[:rows]
    height = 4 * LINE_H + 8 + rows * ROW_H + (4 if rows else 0)
    img = Image.new("RGB", (width, height), PANEL_BG)
    d = ImageDraw.Draw(img)
    font, small = _font(13), _font(10)
    s = frame.status
    d.text((6, 4), f"{name}  ({agent})", fill=TEXT, font=font)
    d.text((width - 74, 4), f"t {frame.t / SIM_HZ:5.1f} s", fill=TEXT, font=font)
    limit = s.get("speed_limit")
    d.text(
        (6, 4 + LINE_H),
        f"speed {frame.speed:4.1f} m/s  cmd {frame.command}  "
        f"route {float(s.get('route_completion', 0.0)):.0%}"
        + (f"  limit {float(limit):.0f}" if limit else "")
        + (f"  light {s['signal_state']}" if s.get("signal_state") else ""),
        fill=TEXT,
        font=font,
    )
    crashes = int(bool(s.get("crashed"))) + int(bool(s.get("hit_static")))
    red, off = int(s.get("red_light") or 0), int(s.get("off_road_steps") or 0)
    fast = int(s.get("speeding_steps") or 0)
    bad = crashes or red or off or fast
    d.text(
        (6, 4 + 2 * LINE_H),
        f"collisions {crashes}  red lights {red}  off-road {off / SIM_HZ:.1f} s  "
        f"speeding {fast / SIM_HZ:.1f} s",
        fill=BAD if bad else DIM,
        font=font,
    )
    y = 4 + 3 * LINE_H
    if outcome is not None:
        result, ds = outcome
        d.text(
            (6, y),
            f"outcome: {result.upper()}   driving score {ds:.1f}",
            fill=GOOD if result == "success" else BAD,
            font=font,
        )
    else:
        x = 6
        for label, colour in (("plan", PLAN), ("expert", EXPERT), ("route", ROUTE)):
            d.ellipse([x, y + 4, x + 8, y + 12], fill=colour)
            d.text((x + 12, y), label, fill=DIM, font=font)
            x += 20 + int(d.textlength(label, font=font))
    y += LINE_H + 4
    _strip(d, strip, y, width, small)
    return np.asarray(img)


def _strip(
    d: Any, strip: Sequence[tuple[str, np.ndarray, set[int]]], y: int, width: int, font: Any
) -> None:
    """One row of cells per extras array, coloured on the row's own scale."""
    # local (import cost): matplotlib, a few hundred ms, only when a GIF has an extras strip;
    # every rollout worker imports this module
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    label_w = 120
    for key, values, marked in strip:
        d.text((6, y), key, fill=DIM, font=font)
        lo, hi = float(values.min()), float(values.max())
        if lo >= 0.0 and abs(float(values.sum()) - 1.0) < 1e-3:
            lo = 0.0  # a distribution: shown against 0 .. its largest weight
        scaled = (values - lo) / (hi - lo) if hi > lo else np.full_like(values, 0.5)
        cell = max(3, min(16, (width - label_w - 6) // len(values)))
        for i, v in enumerate(scaled):
            x = label_w + i * cell
            colour = tuple(int(255 * c) for c in cmap(float(v))[:3])
            d.rectangle(
                [x, y + 1, x + cell - 2, y + ROW_H - 3],
                fill=colour,
                outline=TEXT if i in marked else None,
                width=2 if i in marked else 0,
            )
        y += ROW_H
