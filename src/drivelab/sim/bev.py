"""Vectorised semantic bird's-eye-view raster of a highway-env scene, centred on the ego.

The BEV is the privileged, perception-free view of the scene that experts, auxiliary
losses and visualisation use (the model's *input* is the rendered RGB image, see
:mod:`drivelab.sim.record`). Channels are :data:`drivelab.schema.BEV_CHANNELS`:

``drivable``   255 on every lane of the road network (all lanes' geometry).
``lane_lines`` 255 on continuous lane sides (``CONTINUOUS``/``CONTINUOUS_LINE``: do not
               cross), 128 on striped ones (may cross); drawn solid, one pixel wide.
``vehicles``   255 inside the rotated box of every other vehicle and solid road object
               (obstacles; non-solid landmarks are skipped).
``ego``        255 inside the ego box (always axis-aligned and at the same pixels).
``route``      255 on the route lanes: ``env.unwrapped.route_lanes()`` if the scenario
               defines it, else the ego's ``route`` (IDM/MDP egos), else its current lane.
``signal``     stop lines of ``env.unwrapped.signals()``: 255 when red, 128 when green.

Frame and extent (defaults, all configurable): 64 x 64 pixels at 1 m/px, rotated so that the
ego heading points **up** (row 0 is farthest ahead) and the ego's left is the image's left.
The ego centre sits 48 m below the top edge, so the raster covers 48 m ahead, 16 m behind and
+-32 m to the sides. 48 m is about 2 s at highway speed, the planning horizon (4 waypoints at
2 Hz, TEX-Drive Sec. 4.1); 16 m behind keeps a tailgater or a merging car in view. The probe
of highway-env rendering speed used 128 x 128 at 0.5 m/px for the same extent
(1.7-4.3 ms/frame); at 1 m/px a car is 5 x 2 px, enough for the 64-px CNNs drivelab trains,
and ``size=128, resolution=0.5`` gives the finer raster.

Pixel ``(i, j)`` has its centre at ego-frame ``x = ahead - (i + 0.5) * res`` (forward) and
``y = W * res / 2 - (j + 0.5) * res`` (left), so with the defaults the ego box (5 m x 2 m)
covers rows 45-50 and columns 31-32.

How it is fast: the lane geometry of a road network is converted once (cached per network
object) into straight segments -- a ``StraightLane`` is one exact segment however long, any
other lane (circular, sine, poly) a chain of ``geometry_step``-metre chords. Per frame, all
segments are clipped against the view rectangle at once (Liang-Barsky), the visible parts are
sampled on a lattice of spacing ``res / 2`` along and across the lane (dense enough that every
pixel fully inside a lane contains a sample), and the samples are scattered into the raster
with one fancy-indexed assignment per channel. Vehicles are rotated-box tests of the pixel
centres against every vehicle in view. Measured on the shared 2-core dev machine (loaded):
0.5-0.7 ms/frame on highway-fast / the 3-lane test road, 0.6-1.9 ms/frame on the drivelab
scenarios (ramp merge to roundabout, up to 428 segments); tests/test_sim_record.py times it.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivelab.schema import BEV_CHANNELS

#: value of the signal channel on a stop line, per light state
SIGNAL_VALUES: dict[str, int] = {"red": 255, "green": 128}
#: value of the lane_lines channel per highway-env LineType (NONE = 0 draws nothing)
LINE_VALUES: dict[int, int] = {1: 128, 2: 255, 3: 255}  # STRIPED, CONTINUOUS, CONTINUOUS_LINE

_CH = {name: k for k, name in enumerate(BEV_CHANNELS)}


@dataclass
class _Geometry:
    """Straight segments of every lane of one road network (world frame, highway-env units)."""

    start: np.ndarray  # [S, 2]
    direction: np.ndarray  # [S, 2] unit
    length: np.ndarray  # [S]
    width: np.ndarray  # [S]
    lane: np.ndarray  # [S] int: index into lane_keys
    left: np.ndarray  # [S] int LineType of side 0 (lateral -w/2, the lane's left)
    right: np.ndarray  # [S] int LineType of side 1 (lateral +w/2)
    lane_keys: list[tuple[str, str, int]]
    lane_ids: dict[int, int]  # id(lane object) -> index into lane_keys
    n_lanes: int

    def __post_init__(self) -> None:
        # per frame: which segments draw which lane-line value on which side, in drawing
        # order (striped first, continuous wins), and the route lanes' keys
        self.line_masks: list[tuple[int, int, np.ndarray]] = []
        for value in sorted(set(LINE_VALUES.values())):
            types = [t for t, v in LINE_VALUES.items() if v == value]
            for side, values in enumerate((self.left, self.right)):
                mask = np.isin(values, types)
                if mask.any():
                    self.line_masks.append((value, side, mask))
        self.key_to_id = {key: i for i, key in enumerate(self.lane_keys)}


@dataclass
class _Stack:
    """The segments of several envs' geometries end to end (:meth:`BEVRasterizer.
    render_batch`): ``env`` the env of each segment, ``lane`` an index over all the
    geometries' lanes (env ``k``'s from ``lane_offset[k]``)."""

    start: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    width: np.ndarray
    lane: np.ndarray
    env: np.ndarray
    lane_offset: np.ndarray
    n_lanes: int
    n_envs: int
    line_masks: list[tuple[int, int, np.ndarray]]
    geoms: tuple[_Geometry, ...]

    @classmethod
    def of(cls, geoms: Sequence[_Geometry]) -> _Stack:
        cat = np.concatenate
        sizes = [len(g.length) for g in geoms]
        lanes = np.array([g.n_lanes for g in geoms], dtype=np.int64)
        offset = np.concatenate(([0], np.cumsum(lanes)[:-1])).astype(np.int64)
        masks = []  # the drawing order of _Geometry.line_masks: value, then side
        for value in sorted(set(LINE_VALUES.values())):
            for side in (0, 1):
                parts = [
                    dict(((v, sd), m) for v, sd, m in g.line_masks).get((value, side))
                    for g in geoms
                ]
                if any(m is not None for m in parts):
                    masks.append(
                        (
                            value,
                            side,
                            cat(
                                [
                                    np.zeros(n, bool) if m is None else m
                                    for m, n in zip(parts, sizes, strict=True)
                                ]
                            ),
                        )
                    )
        return cls(
            cat([g.start.reshape(-1, 2) for g in geoms]),
            cat([g.direction.reshape(-1, 2) for g in geoms]),
            cat([g.length for g in geoms]),
            cat([g.width for g in geoms]),
            cat([g.lane.astype(np.int64) + o for g, o in zip(geoms, offset, strict=True)]),
            np.repeat(np.arange(len(geoms)), sizes),
            offset,
            int(lanes.sum()),
            len(geoms),
            masks,
            tuple(geoms),
        )


def _lane_segments(lane: Any, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line vertices ``[n+1, 2]`` and per-chord widths ``[n]`` of one lane."""
    # local (import cost): highway-env takes seconds, and drivelab.data.episodes (dataset
    # readers, DataLoader workers) and drivelab.rl.observation import this module
    from highway_env.road.lane import StraightLane

    length = float(lane.length)
    if type(lane) is StraightLane:  # exact: one segment (a highway lane is 10 km long)
        return np.stack([lane.start, lane.end]).astype(np.float64), np.array([lane.width])
    n = max(1, math.ceil(length / step))
    s = np.linspace(0.0, length, n + 1)
    pts = np.array([lane.position(si, 0.0) for si in s], dtype=np.float64)
    widths = np.array([lane.width_at(m) for m in 0.5 * (s[:-1] + s[1:])])
    return pts, widths


def _build_geometry(network: Any, step: float) -> _Geometry:
    starts, dirs, lens, widths, lane_idx, left, right = [], [], [], [], [], [], []
    keys: list[tuple[str, str, int]] = []
    ids: dict[int, int] = {}
    for _from, tos in network.graph.items():
        for _to, lanes in tos.items():
            for k, lane in enumerate(lanes):
                li = len(keys)
                keys.append((_from, _to, k))
                ids[id(lane)] = li
                pts, w = _lane_segments(lane, step)
                d = np.diff(pts, axis=0)
                seg_len = np.linalg.norm(d, axis=1)
                ok = seg_len > 1e-9
                if not ok.any():
                    continue
                starts.append(pts[:-1][ok])
                dirs.append(d[ok] / seg_len[ok, None])
                lens.append(seg_len[ok])
                widths.append(w[ok])
                lane_idx.append(np.full(int(ok.sum()), li))
                types = lane.line_types or (0, 0)
                left.append(np.full(int(ok.sum()), int(types[0])))
                right.append(np.full(int(ok.sum()), int(types[1])))
    if not starts:
        z2, z1 = np.zeros((0, 2)), np.zeros(0)
        return _Geometry(
            z2, z2, z1, z1, z1.astype(int), z1.astype(int), z1.astype(int), keys, ids, len(keys)
        )
    cat = np.concatenate
    return _Geometry(
        cat(starts),
        cat(dirs),
        cat(lens),
        cat(widths),
        cat(lane_idx),
        cat(left),
        cat(right),
        keys,
        ids,
        len(keys),
    )


def _count_lanes(network: Any) -> int:
    return sum(len(lanes) for tos in network.graph.values() for lanes in tos.values())


class BEVRasterizer:
    """Callable ``env -> uint8 [len(BEV_CHANNELS), H, W]`` semantic BEV (see module docstring).

    Args:
        size: raster size in pixels, ``int`` for square or ``(H, W)``.
        resolution: metres per pixel.
        ahead: metres from the ego centre to the top edge (the rest of ``H * resolution``
            lies behind the ego).
        geometry_step: chord length (m) approximating curved lanes; 1 m keeps the chord error
            of a 10 m-radius turn at 1.25 cm.
    """

    def __init__(
        self,
        size: int | Sequence[int] = 64,
        resolution: float = 1.0,
        ahead: float = 48.0,
        geometry_step: float = 1.0,
    ):
        h, w = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        if h <= 0 or w <= 0 or resolution <= 0:
            raise ValueError(f"BEV size and resolution must be positive, got {size}, {resolution}")
        if not 0 <= ahead <= h * resolution:
            raise ValueError(f"ahead={ahead} m must lie within the raster's {h * resolution} m")
        self.height, self.width = h, w
        self.resolution, self.ahead = float(resolution), float(ahead)
        self.geometry_step = float(geometry_step)
        # view rectangle in the ego frame (x forward, y left)
        self.x_max, self.x_min = self.ahead, self.ahead - h * self.resolution
        self.y_max = w * self.resolution / 2
        self.y_min = -self.y_max
        self.radius = math.hypot(max(self.x_max, -self.x_min), self.y_max)
        xs = self.ahead - (np.arange(h) + 0.5) * self.resolution
        ys = self.y_max - (np.arange(w) + 0.5) * self.resolution
        px, py = np.meshgrid(xs, ys, indexing="ij")
        self._px, self._py = px.ravel(), py.ravel()  # pixel centres, ego frame, [H*W]
        self._xs, self._ys = xs, ys  # the same, per row and per column
        self._cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self._ego_boxes: dict[tuple[float, float], np.ndarray] = {}  # (L, W) -> pixel mask
        self._fracs: dict[int, np.ndarray] = {}  # m -> linspace(-1, 1, m)[None, :]
        self._stacks: dict[tuple[int, ...], _Stack] = {}  # id(geometries) -> _Stack

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(BEV_CHANNELS), self.height, self.width

    # ------------------------------------------------------------------ geometry

    def geometry(self, network: Any) -> _Geometry:
        """The cached segment geometry of ``network`` (rebuilt when lanes were added)."""
        geom = self._cache.get(network)
        if geom is None or geom.n_lanes != _count_lanes(network):
            geom = _build_geometry(network, self.geometry_step)
            self._cache[network] = geom
        return geom

    def _pixels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat pixel indices of the ego-frame points that fall inside the raster."""
        rows = np.floor((self.ahead - x) / self.resolution).astype(np.int64)
        cols = np.floor((self.y_max - y) / self.resolution).astype(np.int64)
        ok = (rows >= 0) & (rows < self.height) & (cols >= 0) & (cols < self.width)
        return rows[ok] * self.width + cols[ok]

    # ------------------------------------------------------------------ rendering

    def __call__(self, env: Any) -> np.ndarray:
        return self.render(env)

    def render(self, env: Any, dynamic: bool = True) -> np.ndarray:
        """The BEV of ``env`` now; ``dynamic=False`` leaves the ``vehicles`` and ``signal``
        channels empty (a caller drawing them itself, :meth:`fill_boxes`)."""
        return self.render_batch([env], dynamic)[0]

    def render_batch(self, envs: Sequence[Any], dynamic: bool = True) -> np.ndarray:
        """``uint8 [len(envs), C, H, W]``: :meth:`render` of several envs in one pass (their
        lane segments end to end, clipped, sampled and scattered together; their boxes in
        one test), each env's BEV bit-identical to its own :meth:`render`."""
        us = [env.unwrapped for env in envs]
        egos = [u.vehicle for u in us]
        n, hw = len(us), self.height * self.width
        pos = np.array([np.asarray(e.position, dtype=np.float64) for e in egos]).reshape(n, 2)
        headings = [float(e.heading) for e in egos]
        c = np.array([math.cos(h) for h in headings])
        s = np.array([math.sin(h) for h in headings])
        out = np.zeros((len(BEV_CHANNELS), n * hw), dtype=np.uint8)
        geoms = [self.geometry(u.road.network) for u in us]
        st = self._stacked(geoms)
        route = np.zeros(st.n_lanes, dtype=bool)
        for k, (u, g) in enumerate(zip(us, geoms, strict=True)):
            route[self._route_ids(u, g) + st.lane_offset[k]] = True
        self._draw_lanes(out, st, pos, c, s, route)
        if dynamic:
            boxes = [box_arrays(self._others(u, e)) for u, e in zip(us, egos, strict=True)]
            counts = [len(b[1]) for b in boxes]
            if sum(counts):
                frame = np.repeat(np.arange(n), counts)
                self.fill_boxes_posed(
                    out[_CH["vehicles"]].reshape(n, hw),
                    np.concatenate([b[0] for b in boxes]),
                    np.concatenate([b[1] for b in boxes]),
                    np.concatenate([b[2] for b in boxes]),
                    frame,
                    pos[frame],
                    np.asarray(headings)[frame],
                    c[frame],
                    s[frame],
                )
        ego_ch = out[_CH["ego"]].reshape(n, hw)
        signal = out[_CH["signal"]].reshape(n, hw)
        for k, (u, e) in enumerate(zip(us, egos, strict=True)):
            ego_ch[k, self._ego_box(e.LENGTH, e.WIDTH)] = 255
            if dynamic:
                self.draw_signals(signal[k], u, pos[k], float(c[k]), float(s[k]))
        if n == 1:  # [C, H*W] is [1, C, H, W] already
            return out.reshape(1, len(BEV_CHANNELS), self.height, self.width)
        out = out.reshape(len(BEV_CHANNELS), n, self.height, self.width)
        return np.ascontiguousarray(out.transpose(1, 0, 2, 3))

    def _stacked(self, geoms: list[_Geometry]) -> _Stack:
        """The segments of ``geoms`` end to end (cached for the same geometries)."""
        key = tuple(id(g) for g in geoms)
        hit = self._stacks.get(key)
        if hit is not None and all(a is b for a, b in zip(hit.geoms, geoms, strict=True)):
            return hit
        if len(self._stacks) >= 16:
            self._stacks.clear()
        st = self._stacks[key] = _Stack.of(geoms)
        return st

    def _ego_box(self, length: float, width: float) -> np.ndarray:
        """The pixels (bool ``[H*W]``) of the ego box: the same for every frame of one size."""
        key = (float(length), float(width))
        box = self._ego_boxes.get(key)
        if box is None:
            box = (np.abs(self._px) <= length / 2 + 1e-6) & (np.abs(self._py) <= width / 2 + 1e-6)
            self._ego_boxes[key] = box
        return box

    def _to_ego(self, wx: np.ndarray, wy: np.ndarray, pos: np.ndarray, c: float, s: float):
        dx, dy = wx - pos[0], wy - pos[1]
        return c * dx + s * dy, s * dx - c * dy  # x forward, y left (see base.world_to_ego)

    def _flat(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat pixel indices of ego-frame points (any shape) and whether each is inside."""
        rows = np.floor((self.ahead - x) / self.resolution).astype(np.int64)
        cols = np.floor((self.y_max - y) / self.resolution).astype(np.int64)
        ok = (rows >= 0) & (rows < self.height) & (cols >= 0) & (cols < self.width)
        return rows * self.width + cols, ok

    def _draw_lanes(
        self,
        out: np.ndarray,
        g: _Stack,
        pos: np.ndarray,
        c: np.ndarray,
        s: np.ndarray,
        route: np.ndarray,
    ) -> None:
        """The static channels of every env of ``g`` into ``out`` ``[C, E*H*W]`` (env ``k``
        at ``[k*H*W, (k+1)*H*W)``), seen from its pose ``pos[k]`` (``c[k], s[k]``: cos and
        sin of its heading); ``route``: bool per lane of ``g``."""
        if not len(g.length):
            return
        e = g.env
        if g.n_envs == 1:  # one pose: scalars (the same sums)
            ce, se, px, py = c[0], s[0], pos[0, 0], pos[0, 1]
        else:
            ce, se, px, py = c[e], s[e], pos[e, 0], pos[e, 1]
        wx, wy = g.start[:, 0] - px, g.start[:, 1] - py
        x0, y0 = ce * wx + se * wy, se * wx - ce * wy  # x forward, y left (see _to_ego)
        dx = ce * g.direction[:, 0] + se * g.direction[:, 1]
        dy = se * g.direction[:, 0] - ce * g.direction[:, 1]
        # Liang-Barsky: clip every segment (parameter t in metres) to the view rectangle
        # grown by half the lane width plus a pixel, so partially visible lanes are kept;
        # the four edges at once (t0: the largest entry, t1: the smallest exit)
        margin = g.width / 2 + self.resolution
        p = np.stack((-dx, dx, -dy, dy))
        q = np.stack(
            (
                x0 - (self.x_min - margin),
                (self.x_max + margin) - x0,
                y0 - (self.y_min - margin),
                (self.y_max + margin) - y0,
            )
        )
        parallel = np.abs(p) < 1e-12
        keep = ~(parallel & (q < 0)).any(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = q / np.where(parallel, 1.0, p)
        t0 = np.where(~parallel & (p < 0), r, 0.0).max(axis=0)
        t1 = np.where(~parallel & (p > 0), r, g.length).min(axis=0)
        vis = np.flatnonzero(keep & (t1 >= t0))
        if not len(vis):
            return
        ds = self.resolution / 2
        span = t1[vis] - t0[vis]
        n = np.floor(span / ds).astype(np.int64) + 2  # samples per segment, both ends included
        seg = np.repeat(vis, n)
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        t = t0[seg] + np.minimum(k * ds, np.repeat(span, n))
        cx, cy = x0[seg] + t * dx[seg], y0[seg] + t * dy[seg]
        # highway-env's lateral axis (-dir_y, dir_x) (+r, the lane's right) in the ego frame
        lx, ly = dy[seg], -dx[seg]
        half = g.width[seg] / 2
        # lateral samples per env: from its widest visible lane (an env with fewer repeats
        # its last sample, the same point again)
        if g.n_envs == 1:
            ms = {0: max(2, math.ceil(float(g.width[vis].max()) / ds) + 1)}
        else:
            envs = g.env[vis]
            wide = np.zeros(g.n_envs)
            np.maximum.at(wide, envs, g.width[vis])
            ms = {j: max(2, math.ceil(float(wide[j]) / ds) + 1) for j in np.unique(envs).tolist()}
        m = max(ms.values())
        if len(set(ms.values())) == 1:
            frac = self._frac(m)
        else:
            table = np.ones((g.n_envs, m))
            for j, mj in ms.items():
                table[j, :mj] = self._frac(mj)[0]
            frac = table[e[seg]]
        # samples exactly on a lane edge would spill into the next pixel: pull them 0.1 mm in
        r = (half[:, None] - 1e-4) * frac  # [N, m]
        ax = cx[:, None] + r * lx[:, None]
        ay = cy[:, None] + r * ly[:, None]
        pix, ok = self._flat(ax, ay)  # [N, m]
        hw = self.height * self.width
        if g.n_envs > 1:
            offset = e[seg] * hw
            pix += offset[:, None]
        out[_CH["drivable"], pix[ok]] = 255
        if route.any():
            on_route = route[g.lane[seg]]
            if on_route.any():
                out[_CH["route"], pix[on_route][ok[on_route]]] = 255
        lines = out[_CH["lane_lines"]]
        edges: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for value, side, mask in g.line_masks:  # striped first, continuous wins
            sel = mask[seg]
            if not sel.any():
                continue
            if side not in edges:
                sign = 1.0 if side else -1.0
                hp, hok = self._flat(cx + sign * half * lx, cy + sign * half * ly)
                if g.n_envs > 1:
                    hp += offset
                edges[side] = hp, hok
            hp, hok = edges[side]
            lines[hp[sel & hok]] = value

    def _frac(self, m: int) -> np.ndarray:
        frac = self._fracs.get(m)
        if frac is None:
            frac = self._fracs[m] = np.linspace(-1.0, 1.0, m)[None, :]
        return frac

    def _route_ids(self, u: Any, g: _Geometry) -> np.ndarray:
        """Indices (into ``g.lane_keys``) of the route lanes, see the module docstring."""
        lanes: Iterable[Any] | None = None
        if callable(getattr(u, "route_lanes", None)):
            lanes = u.route_lanes()
        if not lanes:
            lanes = getattr(u.vehicle, "route", None) or [u.vehicle.lane_index]
        ids: list[int] = []
        key_to_id = g.key_to_id
        for item in lanes:
            if item is None:
                continue
            if isinstance(item, list):  # an index that went through YAML/JSON
                item = tuple(item)
            if isinstance(item, tuple):
                if len(item) == 3 and item[2] is None:  # "any lane of this road"
                    ids += [i for i, key in enumerate(g.lane_keys) if key[:2] == item[:2]]
                elif item in key_to_id:
                    ids.append(key_to_id[item])
            elif id(item) in g.lane_ids:  # a lane object
                ids.append(g.lane_ids[id(item)])
        return np.asarray(ids, dtype=np.int64)

    @staticmethod
    def _others(u: Any, ego: Any) -> list[Any]:
        objs = [v for v in u.road.vehicles if v is not ego]
        objs += [o for o in getattr(u.road, "objects", []) if getattr(o, "solid", True)]
        return objs

    def draw_boxes(
        self, channel: np.ndarray, objs: list[Any], pos: np.ndarray, heading: float
    ) -> None:
        """Fill (255) the pixels of ``channel`` ``[H*W]`` covered by the boxes of ``objs``
        (``position``, ``heading``, ``LENGTH``, ``WIDTH``) seen from the pose ``(pos,
        heading)``: the ``vehicles`` channel's drawing, for scenes recorded earlier too."""
        if not objs:
            return
        xy, hv, half = box_arrays(objs)
        self.fill_boxes(channel[None], xy, hv, half, np.zeros(len(objs), np.int64), pos, heading)

    def fill_boxes(
        self,
        channels: np.ndarray,
        xy: np.ndarray,
        hv: np.ndarray,
        half: np.ndarray,
        frame: np.ndarray,
        pos: np.ndarray,
        heading: float,
    ) -> None:
        """:meth:`draw_boxes` of several frames at once: box ``b`` (world centre ``xy[b]``,
        heading ``hv[b]``, half length and width ``half[b]``) fills ``channels[frame[b]]``
        (``[F, H*W]``). Pixel centres are tested per row and column (the same sums as the
        flat test: the pixel grid is separable)."""
        c, s = math.cos(heading), math.sin(heading)
        self.fill_boxes_posed(channels, xy, hv, half, frame, pos, heading, c, s)

    def fill_boxes_posed(
        self,
        channels: np.ndarray,
        xy: np.ndarray,
        hv: np.ndarray,
        half: np.ndarray,
        frame: np.ndarray,
        pos: np.ndarray,
        heading: Any,
        c: Any,
        s: Any,
    ) -> None:
        """:meth:`fill_boxes` with a pose per box (frames of several envs at once): ``pos``
        ``[2]`` or ``[N, 2]``, ``heading``, ``c``, ``s`` (its cos and sin) scalars or ``[N]``."""
        pos = np.asarray(pos)
        px, py = (pos[0], pos[1]) if pos.ndim == 1 else (pos[:, 0], pos[:, 1])
        dx, dy = xy[:, 0] - px, xy[:, 1] - py
        vx, vy = c * dx + s * dy, s * dx - c * dy  # x forward, y left (see _to_ego)
        half_l, half_w = half[:, 0], half[:, 1]
        near = np.hypot(vx, vy) <= self.radius + np.hypot(half_l, half_w)
        if not near.any():
            return
        vx, vy, rel = vx[near], vy[near], (hv - heading)[near]
        half_l, half_w, frame = half_l[near], half_w[near], frame[near]
        # a world heading h_v points along (cos(h_v - h), -sin(h_v - h)) in the ego frame
        fx, fy = np.cos(rel)[:, None, None], -np.sin(rel)[:, None, None]
        ddx = self._xs[None, :, None] - vx[:, None, None]  # [N, H, 1]
        ddy = self._ys[None, None, :] - vy[:, None, None]  # [N, 1, W]
        along = np.abs(ddx * fx + ddy * fy) <= half_l[:, None, None] + 1e-6
        across = np.abs(-ddx * fy + ddy * fx) <= half_w[:, None, None] + 1e-6
        inside = (along & across).reshape(len(vx), -1)
        if len(channels) == 1:
            channels[0, inside.any(axis=0)] = 255
            return
        if len(channels) <= 8:  # a few frames (one env's history): one test per frame
            for f in np.unique(frame):
                channels[f, inside[frame == f].any(axis=0)] = 255
            return
        # many (several envs' histories): the boxes of each frame OR-ed together in one
        # reduceat over frame-sorted boxes
        if (np.diff(frame) < 0).any():
            order = np.argsort(frame, kind="stable")
            frame, inside = frame[order], inside[order]
        starts = np.flatnonzero(np.concatenate(([True], frame[1:] != frame[:-1])))
        hit = np.logical_or.reduceat(inside, starts, axis=0)
        rows = frame[starts]
        drawn = channels[rows]
        drawn[hit] = 255
        channels[rows] = drawn

    def draw_signals(
        self, channel: np.ndarray, u: Any, pos: np.ndarray, c: float, s: float
    ) -> None:
        """Draw the stop lines of ``u.signals()`` (their :data:`SIGNAL_VALUES`) into
        ``channel`` ``[H*W]`` from the pose ``pos`` (``c, s``: cos, sin of its heading)."""
        if not callable(getattr(u, "signals", None)):
            return
        ds = self.resolution / 2
        for sig in u.signals():
            if sig.state not in SIGNAL_VALUES:
                raise ValueError(
                    f"signal state must be one of {sorted(SIGNAL_VALUES)}, got "
                    f"'{sig.state}' (scenario {type(u).__name__}.signals())"
                )
            width = 4.0
            if sig.lane_index is not None:
                width = float(u.road.network.get_lane(sig.lane_index).width_at(0.0))
            ch, sh = math.cos(sig.heading), math.sin(sig.heading)
            half = width / 2 - 1e-4  # like the lane samples: stay off the pixel edges
            r = np.linspace(-half, half, max(2, math.ceil(width / ds) + 1))
            along = np.array([0.0, ds])
            rr, aa = np.meshgrid(r, along)
            wx = sig.position[0] + aa * ch - rr * sh
            wy = sig.position[1] + aa * sh + rr * ch
            ex, ey = self._to_ego(wx.ravel(), wy.ravel(), pos, c, s)
            channel[self._pixels(ex, ey)] = SIGNAL_VALUES[sig.state]


def box_arrays(objs: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World centres ``[N, 2]``, headings ``[N]`` and half (length, width) ``[N, 2]`` of road
    objects (``position``, ``heading``, ``LENGTH``, ``WIDTH``), as
    :meth:`BEVRasterizer.fill_boxes` reads them."""
    xy = np.array([o.position for o in objs], dtype=np.float64).reshape(-1, 2)
    hv = np.array([o.heading for o in objs], dtype=np.float64)
    half = np.array([(o.LENGTH, o.WIDTH) for o in objs], dtype=np.float64).reshape(-1, 2) / 2
    return xy, hv, half


def rasterize(env: Any, **kwargs: Any) -> np.ndarray:
    """One-off :class:`BEVRasterizer` call (build the rasteriser once in loops: it caches)."""
    return BEVRasterizer(**kwargs)(env)
