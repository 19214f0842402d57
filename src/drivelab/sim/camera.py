"""A forward-facing pinhole camera rendered from the simulator state (vectorised numpy).

:class:`FrontCamera` is a callable ``env -> uint8 [3, H, W]``: the first-person image a
monocular front camera on the ego would see (BYOL-Drive's input), beside the top-down render
(:meth:`drivelab.sim.record.StepRecorder.image`) and the semantic BEV (:mod:`drivelab.sim.bev`).
It is no photo-realistic renderer: flat-shaded geometry, enough for a CNN to read lanes,
vehicles and the signal, and fast (about a millisecond or two per 64 x 64 frame).

Geometry (all public, for BEV lifts à la Lift-Splat: :meth:`FrontCamera.project`,
:meth:`FrontCamera.pixel_rays`, :meth:`FrontCamera.ground_point`, :attr:`intrinsics`,
:attr:`extrinsics`):

* **Ego frame** as everywhere in drivelab (:func:`drivelab.sim.base.world_to_ego`): x forward,
  y left, z up, metres, origin at the ego centre on the ground.
* **Mount:** the optical centre is at ``C = (mount_x, 0, mount_height)``, looking forward,
  pitched ``pitch`` degrees *down*, no roll or yaw.
* **Camera frame** (OpenCV convention): X right, Y down, Z along the optical axis. For an
  ego-frame point ``p`` and ``q = p - C``, with ``θ = pitch``::

      X = -q_y
      Y = -sin θ q_x - cos θ q_z
      Z =  cos θ q_x - sin θ q_z          (depth)

  i.e. ``[X, Y, Z] = R (p - C)`` with ``R`` = :attr:`extrinsics` ``[:3, :3]``.
* **Intrinsics:** square pixels, principal point at the image centre, focal length
  ``f = (W / 2) / tan(fov / 2)`` pixels (``fov`` is horizontal; the vertical field of view
  follows from H). ``u = W/2 + f X / Z`` (column), ``v = H/2 + f Y / Z`` (row), in continuous
  pixel coordinates: pixel ``(i, j)`` covers ``u in [j, j+1)``, ``v in [i, i+1)`` and its
  centre is ``(j + 0.5, i + 0.5)``. The horizon (a ray parallel to the ground) lies at
  ``v = H/2 - f tan θ``.

Defaults, all constructor arguments: 64 x 64 pixels (the model's image size), 90° horizontal
field of view (a wide automotive front camera: a neighbour lane 4 m to the side is in view
from 4 m ahead on), mounted 1.5 m high (roof/windscreen height) above the ego centre, pitched
5° down (the horizon sits ~3 px above the image centre, so most rows show the road), drawing
up to 80 m ahead (beyond, 2.7 s at highway speed, a car is about a pixel tall), rendered at
2x and area-averaged down (:func:`drivelab.sim.image.downsample`: anti-aliased edges, thin
lines stay visible as partial pixels).

Content, painted far to near (painter's algorithm) over a background computed once per camera:

* sky above the horizon (lighter toward it), off-road ground below, with a linear distance
  haze (``fog``: the fraction of haze colour at ``max_distance``) that gives depth cues;
* every lane of the road network as asphalt ground quads: the lane-segment geometry of
  :meth:`drivelab.sim.bev.BEVRasterizer.geometry` (chords of curved lanes joined with mitred
  ends, so curves have no gaps);
* lane lines as ground quads along the lane sides, striped and continuous in their own
  shades, ``line_width + line_pixels * depth / f`` metres wide (a line stays at least
  ``line_pixels`` output pixels wide however far it is);
* other vehicles and solid road objects as 3-D boxes (their length and width, ``vehicle_height``
  tall; obstacles in their own colour), back faces culled, the visible faces shaded by their
  orientation (top lightest, sides, then front/rear) so the shape reads;
* each traffic signal (``env.unwrapped.signals()``) as a 1 m stop-line stripe across its lane
  and a lamp panel above the lane (2.5-3.5 m high, 80% of the lane wide) in the light's
  colour, red or green.

Every polygon is clipped against the near plane ``Z >= near`` in the camera frame before
projection (Sutherland-Hodgman), so a car beside or behind the camera covers only what it
really covers. Polygons are filled by vectorised edge-function tests of the pixel centres in
their bounding boxes; the nearest polygon of each pixel wins (``np.maximum.at`` over the paint
order).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivelab.sim.bev import BEVRasterizer, _Geometry
from drivelab.sim.image import downsample

#: RGB colours (0-255) of the rendered classes
PALETTE: dict[str, tuple[int, int, int]] = {
    "sky": (120, 165, 225),
    "haze": (196, 206, 218),  # the sky at the horizon and the distance fog
    "offroad": (92, 118, 76),
    "asphalt": (78, 80, 86),
    "striped": (178, 178, 170),
    "continuous": (236, 236, 230),
    "vehicle": (40, 92, 205),
    "obstacle": (214, 128, 36),
    "red": (230, 30, 30),
    "green": (30, 205, 70),
}
#: shade factors of a box's faces (top, long sides, front and rear)
FACE_SHADES = {"top": 1.25, "side": 1.0, "end": 0.72}
#: LineType values drawn (highway-env: 1 STRIPED, 2 CONTINUOUS, 3 CONTINUOUS_LINE)
LINE_CLASSES = {1: "striped", 2: "continuous", 3: "continuous"}
#: the signal's lamp panel above its lane: bottom height, height, depth (m), width / lane width
SIGNAL_LAMP = (2.5, 1.0, 0.3, 0.8)

# box corners (local x along the heading, y left, z up) and faces with outward normals
_CORNERS = np.array(
    [[sx, sy, sz] for sz in (0, 1) for sx in (-1, 1) for sy in (-1, 1)], dtype=np.float64
)  # index = 4*z + 2*x + y (x, y in {0: -, 1: +})
_FACES = (  # (corner indices in order around the face, local normal, shade)
    ((2, 3, 7, 6), (1, 0, 0), "end"),  # front
    ((0, 1, 5, 4), (-1, 0, 0), "end"),  # rear
    ((1, 3, 7, 5), (0, 1, 0), "side"),  # left
    ((0, 2, 6, 4), (0, -1, 0), "side"),  # right
    ((4, 5, 7, 6), (0, 0, 1), "top"),
)


def _pair(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)):
        return int(size), int(size)
    h, w = (int(s) for s in size)
    return h, w


class FrontCamera:
    """Callable ``env -> uint8 [3, H, W]`` pinhole front camera (see the module docstring).

    Args:
        size: output ``(H, W)`` (or one int for square), pixels.
        fov: horizontal field of view, degrees (0 < fov < 180).
        mount_height: optical centre above the ground, m.
        mount_x: optical centre ahead of the ego centre, m.
        pitch: downward tilt of the optical axis, degrees.
        max_distance: nothing farther (horizontal distance from the camera) is drawn, m.
        supersample: render at ``k x`` the size and area-average down (1: no anti-aliasing).
        near: near clipping plane, m along the optical axis.
        vehicle_height: height of the vehicle and obstacle boxes, m.
        line_width, line_pixels: lane lines are ``line_width + line_pixels * depth / f`` m
            wide (depth in m, f the output focal length in px).
        fog: haze fraction at ``max_distance`` (0: none), linear in distance.
        geometry_step: chord length (m) of curved lanes (BEVRasterizer's geometry).
    """

    def __init__(
        self,
        size: int | Sequence[int] = (64, 64),
        fov: float = 90.0,
        mount_height: float = 1.5,
        mount_x: float = 0.0,
        pitch: float = 5.0,
        max_distance: float = 80.0,
        supersample: int = 2,
        near: float = 0.1,
        vehicle_height: float = 1.5,
        line_width: float = 0.15,
        line_pixels: float = 0.6,
        fog: float = 0.5,
        geometry_step: float = 2.0,
    ):
        self.height, self.width = _pair(size)
        self.fov, self.pitch = float(fov), float(pitch)
        self.mount_height, self.mount_x = float(mount_height), float(mount_x)
        self.max_distance, self.supersample = float(max_distance), int(supersample)
        self.near, self.vehicle_height = float(near), float(vehicle_height)
        self.line_width, self.line_pixels = float(line_width), float(line_pixels)
        self.fog, self.geometry_step = float(fog), float(geometry_step)
        problems = []
        if self.height <= 0 or self.width <= 0:
            problems.append(f"size must be positive, got {size}")
        if not 0 < self.fov < 180:
            problems.append(f"fov must lie in (0, 180) degrees, got {fov}")
        if not -89 < self.pitch < 89:
            problems.append(f"pitch must lie in (-89, 89) degrees, got {pitch}")
        if self.mount_height <= 0:
            problems.append(f"mount_height must be > 0 m, got {mount_height}")
        if self.max_distance <= 0 or self.near <= 0 or self.vehicle_height <= 0:
            problems.append("max_distance, near and vehicle_height must be > 0")
        if self.supersample < 1:
            problems.append(f"supersample must be >= 1, got {supersample}")
        if not 0 <= self.fog <= 1 or self.line_width < 0 or self.line_pixels < 0:
            problems.append("fog must lie in [0, 1], line_width and line_pixels >= 0")
        if self.geometry_step <= 0:
            problems.append(f"geometry_step must be > 0 m, got {geometry_step}")
        if problems:
            raise ValueError("FrontCamera: " + "; ".join(problems))
        self.focal = (self.width / 2) / math.tan(math.radians(self.fov) / 2)
        th = math.radians(self.pitch)
        st, ct = math.sin(th), math.cos(th)
        self.rotation = np.array([[0.0, -1.0, 0.0], [-st, 0.0, -ct], [ct, 0.0, -st]])
        self.centre = np.array([self.mount_x, 0.0, self.mount_height])
        self._bev = BEVRasterizer(geometry_step=self.geometry_step)  # its geometry cache only
        self._build_background()

    # ------------------------------------------------------------------ public geometry

    @property
    def shape(self) -> tuple[int, int, int]:
        return 3, self.height, self.width

    @property
    def settings(self) -> dict[str, Any]:
        """The constructor arguments as plain data (``FrontCamera(**settings)`` rebuilds it)."""
        return {
            "size": [self.height, self.width],
            "fov": self.fov,
            "mount_height": self.mount_height,
            "mount_x": self.mount_x,
            "pitch": self.pitch,
            "max_distance": self.max_distance,
            "supersample": self.supersample,
            "near": self.near,
            "vehicle_height": self.vehicle_height,
            "line_width": self.line_width,
            "line_pixels": self.line_pixels,
            "fog": self.fog,
            "geometry_step": self.geometry_step,
        }

    @property
    def intrinsics(self) -> np.ndarray:
        """``K [3, 3]`` of the output image: ``[u, v, 1]^T ~ K [X, Y, Z]^T``."""
        return np.array(
            [[self.focal, 0.0, self.width / 2], [0.0, self.focal, self.height / 2], [0, 0, 1.0]]
        )

    @property
    def extrinsics(self) -> np.ndarray:
        """``[4, 4]`` ego -> camera transform: ``[X, Y, Z, 1] = E [x, y, z, 1]``."""
        e = np.eye(4)
        e[:3, :3] = self.rotation
        e[:3, 3] = -self.rotation @ self.centre
        return e

    def project(
        self, points: np.ndarray, scale: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ego-frame points ``[..., 3]`` -> ``(u, v, depth)``, each ``[...]``.

        ``u`` column and ``v`` row in continuous pixel coordinates of the output image
        (``scale`` > 1: of the image ``scale`` times larger), ``depth`` the camera-frame Z in
        m. Points with ``depth <= 0`` (behind the camera) get NaN ``u``, ``v``.
        """
        cam = self.to_camera(points)
        depth = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(depth > 0, 1.0 / depth, np.nan)
        f = self.focal * scale
        u = self.width * scale / 2 + f * cam[..., 0] * inv
        v = self.height * scale / 2 + f * cam[..., 1] * inv
        return u, v, depth

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Ego-frame points ``[..., 3]`` -> camera frame ``[..., 3]`` (X right, Y down, Z ahead)."""
        return (np.asarray(points, dtype=np.float64) - self.centre) @ self.rotation.T

    def pixel_rays(self, scale: int = 1) -> np.ndarray:
        """``[H, W, 3]`` unit ray directions (ego frame) through the pixel centres."""
        h, w = self.height * scale, self.width * scale
        f = self.focal * scale
        u = np.arange(w) + 0.5
        v = np.arange(h) + 0.5
        uu, vv = np.meshgrid(u, v)
        cam = np.stack([(uu - w / 2) / f, (vv - h / 2) / f, np.ones_like(uu)], axis=-1)
        ego = cam @ self.rotation  # R^T d for each ray (R is orthonormal)
        return ego / np.linalg.norm(ego, axis=-1, keepdims=True)

    def ground_point(self, u: np.ndarray | float, v: np.ndarray | float) -> np.ndarray:
        """Where the rays through pixel coordinates ``(u, v)`` meet the ground ``z = 0``:
        ego-frame ``[..., 3]``, NaN for rays at or above the horizon."""
        u, v = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
        cam = np.stack(
            [
                (u - self.width / 2) / self.focal,
                (v - self.height / 2) / self.focal,
                np.ones_like(u),
            ],
            axis=-1,
        )
        ray = cam @ self.rotation
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(ray[..., 2] < 0, -self.mount_height / ray[..., 2], np.nan)
        return self.centre + t[..., None] * ray

    def ground_table(self) -> np.ndarray:
        """``[H, W, 3]`` ground point of every pixel centre (NaN above the horizon): the
        inverse-perspective lookup a BEV lift starts from."""
        v, u = np.meshgrid(np.arange(self.height) + 0.5, np.arange(self.width) + 0.5, indexing="ij")
        return self.ground_point(u, v)

    # ------------------------------------------------------------------ rendering

    def _build_background(self) -> None:
        """Sky and off-road ground of the supersampled frame plus its per-pixel haze."""
        k = self.supersample
        self._hs, self._ws = self.height * k, self.width * k
        rays = self.pixel_rays(k).reshape(-1, 3)
        down = rays[:, 2] < -1e-9
        with np.errstate(divide="ignore"):
            t = np.where(down, -self.mount_height / np.where(down, rays[:, 2], -1.0), np.inf)
        dist = t * np.hypot(rays[:, 0], rays[:, 1])  # horizontal distance of the ground hit
        haze_frac = self.fog * np.clip(dist / self.max_distance, 0.0, 1.0)
        ground = down & (dist <= self.max_distance)
        haze = np.asarray(PALETTE["haze"], np.float64)
        sky = np.asarray(PALETTE["sky"], np.float64)
        elev = np.clip(rays[:, 2], 0.0, 1.0) ** 0.5  # 0 at the horizon
        bg = haze[None] * (1 - elev[:, None]) + sky[None] * elev[:, None]
        off = np.asarray(PALETTE["offroad"], np.float64)
        bg = np.where(
            down[:, None],
            off[None] * (1 - haze_frac[:, None]) + haze[None] * haze_frac[:, None],
            bg,
        )
        self._background = bg
        self._haze = haze
        #: haze of each pixel's ground point (ground polygons); fog beyond max_distance
        self._ground_haze = np.where(ground, haze_frac, self.fog)

    def _mitre(self, geom: _Geometry) -> tuple[np.ndarray, np.ndarray]:
        """World-frame lateral offsets (unit across, mitred) at each segment's two ends, so
        consecutive chords of a curved lane share their end edges (no gaps at the outside)."""
        cached = getattr(geom, "_camera_mitre", None)  # cached with the geometry itself
        if cached is not None:
            return cached
        d = geom.direction
        lat = np.stack([-d[:, 1], d[:, 0]], axis=1)  # highway-env's lateral (+r: the right)
        lat0, lat1 = lat.copy(), lat.copy()
        if len(d) > 1:
            end = geom.start + d * geom.length[:, None]
            joined = (geom.lane[1:] == geom.lane[:-1]) & (
                np.linalg.norm(geom.start[1:] - end[:-1], axis=1) < 1e-6
            )
            mid = lat[1:] + lat[:-1]
            norm = np.linalg.norm(mid, axis=1, keepdims=True)
            ok = joined & (norm[:, 0] > 0.5)  # turns sharper than 120° keep their own edges
            cos_half = np.maximum(norm[:, 0] / 2, 1e-6)
            mitred = mid / np.maximum(norm, 1e-9) / cos_half[:, None]
            lat1[:-1][ok] = mitred[ok]
            lat0[1:][ok] = mitred[ok]
        geom._camera_mitre = (lat0, lat1)  # type: ignore[attr-defined]
        return lat0, lat1

    def __call__(self, env: Any) -> np.ndarray:
        return downsample(self.render(env), (self.height, self.width))

    def render(self, env: Any) -> np.ndarray:
        """The supersampled frame, ``uint8 [H*k, W*k, 3]`` (before the area average)."""
        u = env.unwrapped
        ego = u.vehicle
        pos = np.asarray(ego.position, dtype=np.float64)
        heading = float(ego.heading)
        c, s = math.cos(heading), math.sin(heading)
        polys: list[np.ndarray] = []  # [P, V, 3] ego-frame polygons, in paint order
        colours: list[np.ndarray] = []  # [P, 3]
        hazes: list[np.ndarray] = []  # [P]: -1 = ground (per-pixel haze), else the value

        # (centre xy, heading, half length, half width, z0, z1, rgb, shaded faces)
        boxes: list[tuple] = []
        geom = self._bev.geometry(u.road.network)
        self._lanes(geom, pos, c, s, polys, colours, hazes)
        self._signals(u, pos, heading, polys, colours, hazes, boxes)
        self._boxes(u, ego, pos, heading, boxes, polys, colours, hazes)

        out = self._background.copy()
        if polys:
            pix, pid = self._fill(np.concatenate(polys))
            if len(pix):
                colour = np.concatenate(colours)
                haze = np.concatenate(hazes)
                winner = np.full(self._hs * self._ws, -1, dtype=np.int64)
                np.maximum.at(winner, pix, pid)
                painted = np.flatnonzero(winner >= 0)
                w = winner[painted]
                f = np.where(haze[w] < 0, self._ground_haze[painted], haze[w])[:, None]
                out[painted] = colour[w] * (1 - f) + self._haze[None] * f
        img = np.clip(np.rint(out), 0, 255).astype(np.uint8)
        return img.reshape(self._hs, self._ws, 3)

    # ------------------------------------------------------------------ scene polygons

    def _ego_xy(self, wx, wy, pos, c, s):
        dx, dy = wx - pos[0], wy - pos[1]
        return c * dx + s * dy, s * dx - c * dy

    def _lanes(self, g: _Geometry, pos, c, s, polys, colours, hazes) -> None:
        if not len(g.length):
            return
        x0, y0 = self._ego_xy(g.start[:, 0], g.start[:, 1], pos, c, s)
        dx = c * g.direction[:, 0] + s * g.direction[:, 1]
        dy = s * g.direction[:, 0] - c * g.direction[:, 1]
        # Liang-Barsky: clip the centre lines to the box the camera can see (+ half a lane)
        margin = g.width / 2 + 1.0
        reach = self.max_distance + margin
        side = reach * math.tan(math.radians(min(self.fov, 170.0)) / 2) + margin
        t0 = np.zeros_like(g.length)
        t1 = g.length.copy()
        keep = np.ones(len(t0), dtype=bool)
        for p, q in (
            (-dx, x0 - (self.mount_x - margin)),
            (dx, self.mount_x + reach - x0),
            (-dy, y0 + side),
            (dy, side - y0),
        ):
            parallel = np.abs(p) < 1e-12
            keep &= ~(parallel & (q < 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
            t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
            t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
        vis = np.flatnonzero(keep & (t1 > t0))
        if not len(vis):
            return
        lat0w, lat1w = self._mitre(g)
        frac0 = (t0[vis] / g.length[vis])[:, None]
        frac1 = (t1[vis] / g.length[vis])[:, None]
        lw0 = lat0w[vis] * (1 - frac0) + lat1w[vis] * frac0  # world lateral at the clip ends
        lw1 = lat0w[vis] * (1 - frac1) + lat1w[vis] * frac1

        def ego_dir(v):  # world direction -> ego frame
            return np.stack([c * v[:, 0] + s * v[:, 1], s * v[:, 0] - c * v[:, 1]], axis=1)

        l0, l1 = ego_dir(lw0), ego_dir(lw1)
        p0 = np.stack([x0[vis] + t0[vis] * dx[vis], y0[vis] + t0[vis] * dy[vis]], axis=1)
        p1 = np.stack([x0[vis] + t1[vis] * dx[vis], y0[vis] + t1[vis] * dy[vis]], axis=1)
        half = (g.width[vis] / 2)[:, None]

        def quad(a0, a1, b1, b0):  # [N, 2] x 4 -> [N, 4, 3] on the ground
            q = np.stack([a0, a1, b1, b0], axis=1)
            return np.concatenate([q, np.zeros(q.shape[:2] + (1,))], axis=2)

        road = quad(p0 - half * l0, p1 - half * l1, p1 + half * l1, p0 + half * l0)
        self._add(polys, colours, hazes, road, PALETTE["asphalt"], -1.0)
        rot = self.rotation[2]  # depth of a ground point: row Z of R (p - C)

        def depth(p):
            return np.maximum((p[:, 0] - self.mount_x) * rot[0] - self.mount_height * rot[2], 0.0)

        for name in ("striped", "continuous"):  # continuous painted last: it wins
            types = [t for t, n in LINE_CLASSES.items() if n == name]
            for types_side, sign in ((g.left[vis], -1.0), (g.right[vis], 1.0)):
                sel = np.isin(types_side, types)
                if not sel.any():
                    continue
                e0 = p0[sel] + sign * half[sel] * l0[sel]
                e1 = p1[sel] + sign * half[sel] * l1[sel]
                w0 = (self.line_width + self.line_pixels * depth(e0) / self.focal)[:, None] / 2
                w1 = (self.line_width + self.line_pixels * depth(e1) / self.focal)[:, None] / 2
                line = quad(
                    e0 - w0 * l0[sel], e1 - w1 * l1[sel], e1 + w1 * l1[sel], e0 + w0 * l0[sel]
                )
                self._add(polys, colours, hazes, line, PALETTE[name], -1.0)

    def _signals(self, u: Any, pos, heading, polys, colours, hazes, boxes) -> None:
        if not callable(getattr(u, "signals", None)):
            return
        for sig in u.signals():
            if sig.state not in ("red", "green"):
                raise ValueError(
                    f"signal state must be red or green, got '{sig.state}' "
                    f"(scenario {type(u).__name__}.signals())"
                )
            width = 4.0
            if sig.lane_index is not None:
                width = float(u.road.network.get_lane(sig.lane_index).width_at(0.0))
            c, s = math.cos(heading), math.sin(heading)
            x, y = self._ego_xy(sig.position[0], sig.position[1], pos, c, s)
            if math.hypot(x - self.mount_x, y) > self.max_distance + width:
                continue
            rel = sig.heading - heading
            fx, fy = math.cos(rel), -math.sin(rel)  # the controlled direction in the ego frame
            ax, ay = -fy, fx  # across the lane (ego left of it)
            half = width / 2
            p = np.array([x, y])
            f, a = np.array([fx, fy]), np.array([ax, ay])
            stripe = np.array(
                [p - half * a, p - half * a + 1.0 * f, p + half * a + 1.0 * f, p + half * a]
            )
            stripe = np.concatenate([stripe, np.zeros((4, 1))], axis=1)[None]
            self._add(polys, colours, hazes, stripe, PALETTE[sig.state], -1.0)
            z0, tall, deep, across = SIGNAL_LAMP
            lamp = (p, rel, deep / 2, across * half, z0, z0 + tall, PALETTE[sig.state], False)
            boxes.append(lamp)  # a light: unshaded

    def _boxes(self, u: Any, ego: Any, pos, heading, items, polys, colours, hazes) -> None:
        c, s = math.cos(heading), math.sin(heading)
        objs = [v for v in u.road.vehicles if v is not ego]
        solid = [o for o in getattr(u.road, "objects", []) if getattr(o, "solid", True)]
        for kind, group in (("vehicle", objs), ("obstacle", solid)):
            for o in group:
                x, y = self._ego_xy(o.position[0], o.position[1], pos, c, s)
                if math.hypot(x - self.mount_x, y) > self.max_distance + o.LENGTH:
                    continue
                items.append(
                    (
                        np.array([x, y]),
                        float(o.heading) - heading,
                        o.LENGTH / 2,
                        o.WIDTH / 2,
                        0.0,
                        self.vehicle_height,
                        PALETTE[kind],
                        True,
                    )
                )
        if not items:
            return
        cam_xy = np.array([self.mount_x, 0.0])
        items.sort(key=lambda it: -float(np.hypot(*(it[0] - cam_xy))))  # far to near
        for centre, rel, hl, hw, z0, z1, colour, shaded in items:
            fx, fy = math.cos(rel), -math.sin(rel)  # world heading h_v -> ego (cos, -sin)
            rot = np.array([[fx, -fy], [fy, fx]])  # local (along, left) -> ego xy
            local = _CORNERS * np.array([hl, hw, 1.0])
            xy = local[:, :2] @ rot.T + centre
            z = np.where(_CORNERS[:, 2] > 0, z1, z0)
            corners = np.concatenate([xy, z[:, None]], axis=1)  # [8, 3]
            faces, shades = [], []
            for idx, normal, shade in _FACES:
                n = np.array([*(rot @ np.array(normal[:2], float)), normal[2]])
                face = corners[list(idx)]
                if np.dot(self.centre - face.mean(axis=0), n) <= 1e-9:
                    continue  # back face
                faces.append(face)
                shades.append(FACE_SHADES[shade] if shaded else 1.0)
            if not faces:
                continue
            depth = float(np.hypot(*(centre - cam_xy)))
            base = np.asarray(colour, np.float64)
            col = np.clip(base[None] * np.array(shades)[:, None], 0, 255)
            polys.append(np.stack(faces))
            colours.append(col)
            hazes.append(np.full(len(faces), self.fog * min(depth / self.max_distance, 1.0)))

    @staticmethod
    def _add(polys, colours, hazes, quads: np.ndarray, colour, haze: float) -> None:
        if len(quads):
            polys.append(quads)
            colours.append(np.tile(np.asarray(colour, np.float64), (len(quads), 1)))
            hazes.append(np.full(len(quads), float(haze)))

    # ------------------------------------------------------------------ rasterisation

    def _clip_near(self, cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame convex polygons ``[P, V, 3]`` clipped to ``Z >= near``:
        ``[P, V+1, 3]`` (the last vertex repeated as padding) and which are non-empty."""
        n_poly, n_vert = cam.shape[:2]
        a, b = cam, np.roll(cam, -1, axis=1)
        za, zb = a[..., 2], b[..., 2]
        ina, inb = za >= self.near, zb >= self.near
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(ina != inb, (self.near - za) / (zb - za), 0.0)
        inter = a + t[..., None] * (b - a)
        cand = np.stack([a, inter], axis=2).reshape(n_poly, 2 * n_vert, 3)
        keep = np.stack([ina, ina != inb], axis=2).reshape(n_poly, 2 * n_vert)
        count = keep.sum(axis=1)
        order = np.argsort(~keep, axis=1, kind="stable")
        cand = np.take_along_axis(cand, order[..., None], axis=1)
        slots = np.minimum(np.arange(n_vert + 1)[None], np.maximum(count - 1, 0)[:, None])
        return np.take_along_axis(cand, slots[..., None], axis=1), count >= 3

    def _fill(self, polys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres (flat indices of the supersampled frame) inside each ego-frame convex
        polygon ``[P, V, 3]``, and that polygon's index (its paint order)."""
        cam = self.to_camera(polys)
        front = (cam[..., 2] >= self.near).any(axis=1)
        ids = np.flatnonzero(front)
        if not len(ids):
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        clipped, ok = self._clip_near(cam[ids])
        ids, clipped = ids[ok], clipped[ok]
        k = self.supersample
        f = self.focal * k
        px = self._ws / 2 + f * clipped[..., 0] / clipped[..., 2]
        py = self._hs / 2 + f * clipped[..., 1] / clipped[..., 2]
        # scanlines: the rows of pixel centres each polygon spans, then per row the one
        # interval of centres inside it (convex), found from the edges that cross the row
        empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
        i0 = np.clip(np.ceil(py.min(axis=1) - 0.5), 0, self._hs).astype(np.int64)
        i1 = np.clip(np.floor(py.max(axis=1) - 0.5), -1, self._hs - 1).astype(np.int64)
        off = (px.max(axis=1) < 0.5) | (px.min(axis=1) > self._ws - 0.5)
        bh = np.where(off, 0, np.maximum(i1 - i0 + 1, 0))
        live = np.flatnonzero(bh > 0)
        if not len(live):
            return empty
        bh = bh[live]
        rel = np.repeat(np.arange(len(live)), bh)  # (polygon, row) pairs: polygon row in live
        ii = i0[live][rel] + np.arange(int(bh.sum())) - np.repeat(np.cumsum(bh) - bh, bh)
        yc = ii + 0.5
        vx, vy = px[live], py[live]
        nx, ny = np.roll(vx, -1, axis=1), np.roll(vy, -1, axis=1)
        xl = np.full(len(ii), np.inf)
        xr = np.full(len(ii), -np.inf)
        for e in range(vx.shape[1]):
            ya, yb, xa, xb = vy[rel, e], ny[rel, e], vx[rel, e], nx[rel, e]
            span = (np.minimum(ya, yb) <= yc) & (yc <= np.maximum(ya, yb)) & (ya != yb)
            with np.errstate(divide="ignore", invalid="ignore"):
                x = xa + (yc - ya) / (yb - ya) * (xb - xa)
            xl = np.where(span, np.minimum(xl, x), xl)
            xr = np.where(span, np.maximum(xr, x), xr)
        ok = np.isfinite(xl) & np.isfinite(xr)
        j0 = np.clip(np.ceil(np.where(ok, xl, 0.0) - 0.5), 0, self._ws).astype(np.int64)
        j1 = np.clip(np.floor(np.where(ok, xr, -1.0) - 0.5), -1, self._ws - 1).astype(np.int64)
        count = np.where(ok, np.maximum(j1 - j0 + 1, 0), 0)
        total = int(count.sum())
        if not total:
            return empty
        run = np.repeat(np.arange(len(ii)), count)
        jj = j0[run] + np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        return ii[run] * self._ws + jj, ids[live[rel[run]]]
