"""One control step of a scenario env -> one record of :data:`drivelab.schema.STEP_FIELDS`.

:class:`StepRecorder` reads the env *after* ``reset``/``step`` (the state the policy acts on)
and returns a dict with exactly the STEP_FIELDS keys, each without the leading ``T`` axis;
:func:`stack_steps` stacks an episode's records into the ``[T, ...]`` arrays stored on disk
and :func:`check_steps` validates them against STEP_FIELDS. :func:`future_waypoints` turns
the 10 Hz pose log into the 2 Hz waypoint labels (TEX-Drive Sec. 4.1: 4 future steps at
2 Hz) and :func:`future_neighbours` the neighbour log into the matching future boxes the
open-loop collision metric (:func:`drivelab.eval.metrics.open_loop_metrics`) needs.

Sign conventions. ``pose`` and ``neighbours`` are in highway-env's world frame (x east,
y down, heading growing toward +y) so they can be replayed against the map. Everything
ego-relative follows drivelab's ego frame (x forward, **y left**, :func:`base.world_to_ego`):
``goal_xy``; and in ``ego``, ``heading`` (relative to the lane, + = pointing left of the lane
direction), ``steering`` (+ = steering left, i.e. the *negated* highway-env steering angle)
and ``lateral_offset`` (+ = left of the lane centre). ``action`` is the env's own
ContinuousAction ``[acc, steer]`` in [-1, 1], where steer + is a right turn.

Rendering: highway-env draws nothing when ``SDL_VIDEODRIVER=dummy`` (its viewer disables
itself and every frame is zeros; docs/architecture.md), so :meth:`StepRecorder.image`
refuses to render in that case, and also when a frame comes back all zeros for any other
reason, raising :class:`drivelab.errors.DataError` rather than writing blank training data.
"""

from __future__ import annotations

import inspect
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from drivelab.errors import DataError
from drivelab.schema import (
    BEV_CHANNELS,
    DEFAULT_SENSORS,
    OPTIONAL_STEP_FIELDS,
    SENSORS,
    STEP_FIELDS,
)
from drivelab.sim.base import BASE_CONFIG, world_to_ego
from drivelab.sim.bev import BEVRasterizer
from drivelab.sim.camera import FrontCamera
from drivelab.sim.image import downsample  # noqa: F401 - re-exported (its old home)

#: columns of one ``neighbours`` row (STEP_FIELDS["neighbours"])
NEIGHBOUR_FIELDS = ("present", "x", "y", "vx", "vy", "heading", "length")
#: columns of one :func:`future_neighbours` row (ego frame at the label's time)
FUTURE_NEIGHBOUR_FIELDS = ("present", "x", "y", "heading", "length", "width")
#: highway-env's vehicle width (m); the neighbour log stores lengths only
DEFAULT_WIDTH = 2.0


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def check_render_driver() -> None:
    """Raise :class:`DataError` if ``SDL_VIDEODRIVER=dummy``: highway-env then renders zeros."""
    if os.environ.get("SDL_VIDEODRIVER", "") == "dummy":
        raise DataError(
            "SDL_VIDEODRIVER=dummy is set: highway-env disables drawing under the dummy video "
            "driver and every rendered frame is black, which would silently record blank "
            "images. Unset it (rgb_array rendering works headless) or set "
            "SDL_VIDEODRIVER=offscreen."
        )


class StepRecorder:
    """Turns the current env state into one STEP_FIELDS record (see the module docstring).

    Args:
        image_size: side (or ``(H, W)``) of the stored RGB image; the env's render (the
            128 x 128 screen of ``base.BASE_CONFIG``) is area-averaged down to it.
        neighbours: M, the number of nearest other vehicles stored per step.
        bev: a :class:`BEVRasterizer`, keyword arguments for one (defaults: 64 x 64,
            1 m/px, 48 m ahead), or ``False`` to skip the raster (closed-loop evaluation does
            not need it): records then have no ``"bev"`` key.
        include_objects: also count solid road objects (static obstacles) as neighbours;
            they are what the ego can collide with, and the BEV draws them as vehicles.
        colour_gain, colour_offset: a camera colour response applied to the stored RGB
            after the downsampling, ``clip(round(rgb * gain + offset), 0, 255)`` per channel
            (``[r, g, b]``, or one number for all three; None: identity). Set by
            ``collect.camera`` (:func:`camera_settings`) to give a dataset its own sensor
            (Open X-AV's camera gap); closed-loop evaluation never sets them.
        sensors: which cameras to render (``collect.sensors``, :data:`SENSORS`):
            ``topdown`` is the ``image`` field (every dataset has it), ``front`` the
            ``front`` field (:class:`drivelab.sim.camera.FrontCamera`). Closed-loop evaluation
            renders only the sensor its model sees (:func:`sensor_recorder`), and none
            (``()``) for an agent that reads no frame.
        front: the front camera, or keyword arguments for one (its ``size`` defaults to
            ``image_size``), used when ``sensors`` has ``front``.
    """

    def __init__(
        self,
        image_size: int | Sequence[int] = 64,
        neighbours: int = 8,
        bev: BEVRasterizer | Mapping[str, Any] | bool | None = None,
        include_objects: bool = True,
        colour_gain: float | Sequence[float] | None = None,
        colour_offset: float | Sequence[float] | None = None,
        sensors: Sequence[str] = DEFAULT_SENSORS,
        front: Any = None,
    ):
        self.image_size = (
            (image_size, image_size)
            if isinstance(image_size, int)
            else (int(image_size[0]), int(image_size[1]))
        )
        if neighbours < 0:
            raise ValueError(f"neighbours must be >= 0, got {neighbours}")
        self.num_neighbours = int(neighbours)
        if bev is False:
            self.bev: BEVRasterizer | None = None
        elif isinstance(bev, BEVRasterizer):
            self.bev = bev
        else:
            self.bev = BEVRasterizer(**dict(bev if isinstance(bev, Mapping) else {}))
        self.include_objects = include_objects
        self.colour_gain = _rgb(colour_gain, "colour_gain", 1.0)
        self.colour_offset = _rgb(colour_offset, "colour_offset", 0.0)
        # () renders no camera: a closed-loop agent that reads no frame (drivelab.eval.rollout)
        self.sensors = () if sensors == () else check_sensors(sensors, "sensors")
        self.front = None
        if "front" in self.sensors:
            if isinstance(front, FrontCamera):
                self.front = front
            else:
                self.front = FrontCamera(**front_settings(front, self.image_size))

    @property
    def bev_size(self) -> tuple[int, int] | None:
        """``(Hb, Wb)`` of the BEV raster, None when it is skipped."""
        return None if self.bev is None else (self.bev.height, self.bev.width)

    # ------------------------------------------------------------------ fields

    def image(self, env: Any) -> np.ndarray:
        """``uint8 [3, H, W]``: ``env.render()`` area-averaged to ``image_size``."""
        check_render_driver()
        frame = env.render()
        if frame is None:
            raise DataError(
                "env.render() returned None: create the scenario env with "
                "render_mode='rgb_array' to record images."
            )
        frame = np.asarray(frame)
        if frame.max() == 0:
            raise DataError(
                "env.render() returned an all-black frame: highway-env's viewer is not "
                "drawing (is SDL_VIDEODRIVER=dummy set, or the viewer disabled?)."
            )
        return self.colour(downsample(frame, self.image_size))

    def colour(self, image: np.ndarray) -> np.ndarray:
        """``uint8 [3, H, W]`` through the camera's colour response (identity by default)."""
        if self.colour_gain is None and self.colour_offset is None:
            return image
        gain = np.ones(3) if self.colour_gain is None else np.asarray(self.colour_gain)
        offset = np.zeros(3) if self.colour_offset is None else np.asarray(self.colour_offset)
        out = image.astype(np.float64) * gain[:, None, None] + offset[:, None, None]
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)

    @staticmethod
    def reference_lane(env: Any) -> Any:
        """The lane ``heading``/``lateral_offset`` are measured against.

        The ego's current lane, unless the scenario defines ``route_lanes()`` and the current
        lane's road is not on the route (e.g. the closest lane inside a junction is a crossing
        one): then the nearest route lane.
        """
        u = env.unwrapped
        ego = u.vehicle
        route = u.route_lanes() if callable(getattr(u, "route_lanes", None)) else None
        if not route:
            return ego.lane
        graph = u.road.network.graph
        lanes, roads = [], set()
        for item in route:
            if isinstance(item, (tuple, list)):  # a lane index (from, to, id); id None = any
                _from, _to, _id = item
                roads.add((_from, _to))
                road = graph[_from][_to]
                lanes += road if _id is None else [road[_id]]
            else:  # a lane object
                lanes.append(item)
        if ego.lane_index is not None and tuple(ego.lane_index[:2]) in roads:
            return ego.lane
        if any(lane is ego.lane for lane in lanes):
            return ego.lane
        return min(lanes, key=lambda lane: lane.distance(ego.position))

    @staticmethod
    def ego_state(env: Any) -> np.ndarray:
        """``float32 [5]``: speed m/s, heading rad, steering rad, acceleration m/s^2, lateral m.

        Steering and acceleration are the ego's last *applied* action (``vehicle.action``
        after highway-env's clipping), heading and lateral offset are relative to
        :meth:`reference_lane`; signs follow the ego frame (+ = left).
        """
        ego = env.unwrapped.vehicle
        lane = StepRecorder.reference_lane(env)
        s, r = lane.local_coordinates(ego.position)
        heading = -float(_wrap(ego.heading - lane.heading_at(s)))
        action = getattr(ego, "action", None) or {}
        steering = -float(action.get("steering", 0.0))
        accel = float(action.get("acceleration", 0.0))
        return np.array([ego.speed, heading, steering, accel, -r], dtype=np.float32)

    def neighbours(self, env: Any) -> np.ndarray:
        """``float32 [M, 7]``: present, x, y, vx, vy, heading, length (world), nearest first."""
        u = env.unwrapped
        ego = u.vehicle
        others = [v for v in u.road.vehicles if v is not ego]
        if self.include_objects:
            others += [o for o in getattr(u.road, "objects", []) if getattr(o, "solid", True)]
        out = np.zeros((self.num_neighbours, len(NEIGHBOUR_FIELDS)), dtype=np.float32)
        if not others or not self.num_neighbours:
            return out
        pos = np.array([o.position for o in others], dtype=np.float64)
        order = np.argsort(np.linalg.norm(pos - ego.position, axis=1), kind="stable")
        for row, k in enumerate(order[: self.num_neighbours]):
            o = others[k]
            vel = o.velocity
            out[row] = (1.0, o.position[0], o.position[1], vel[0], vel[1], o.heading, o.LENGTH)
        return out

    @staticmethod
    def pose(env: Any) -> np.ndarray:
        """``float32 [3]``: ego world x, y, heading (highway-env frame)."""
        ego = env.unwrapped.vehicle
        return np.array([ego.position[0], ego.position[1], ego.heading], dtype=np.float32)

    # ------------------------------------------------------------------ one step

    def record(
        self, env: Any, action: Sequence[float] | np.ndarray, perturbed: bool = False
    ) -> dict[str, np.ndarray]:
        """The STEP_FIELDS record of the current state; ``action`` is the expert's next
        ``[acc, steer]``; ``perturbed``: the caller executes a noisy version of it instead."""
        u = env.unwrapped
        ego = u.vehicle
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (2,):
            raise DataError(
                f"action must be ContinuousAction [acc, steer], got shape {action.shape}"
            )
        goal = world_to_ego(
            np.asarray(u.goal_position(), dtype=np.float64), ego.position, ego.heading
        )
        out = {
            "image": self.image(env) if "topdown" in self.sensors else None,
            "ego": self.ego_state(env),
            "command": np.int8(u.command()),
            "goal_xy": goal.astype(np.float32),
            "bev": None,
            "action": action,
            "pose": self.pose(env),
            "neighbours": self.neighbours(env),
            "perturbed": np.bool_(perturbed),
        }
        if self.bev is None:
            del out["bev"]
        else:
            out["bev"] = self.bev(env)
        if out["image"] is None:
            del out["image"]
        if self.front is not None:
            out["front"] = self.front(env)
        return out

    __call__ = record

    def step_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-step shape of every STEP_FIELDS entry this recorder produces."""
        h, w = self.image_size
        shapes = {
            "image": (3, h, w) if "topdown" in self.sensors else None,
            "ego": (5,),
            "command": (),
            "goal_xy": (2,),
            "bev": None if self.bev is None else self.bev.shape,
            "action": (2,),
            "pose": (3,),
            "neighbours": (self.num_neighbours, len(NEIGHBOUR_FIELDS)),
            "perturbed": (),
            "front": None if self.front is None else self.front.shape,
        }
        return {k: v for k, v in shapes.items() if v is not None}


def _rgb(
    value: float | Sequence[float] | None, name: str, identity: float
) -> tuple[float, float, float] | None:
    """``value`` as ``(r, g, b)``; None when it is None or the identity everywhere."""
    if value is None:
        return None
    values = [float(value)] * 3 if np.isscalar(value) else [float(v) for v in value]
    if len(values) != 3 or not all(np.isfinite(values)):
        raise DataError(f"{name} must be one number or [r, g, b], got {value!r}")
    if name == "colour_gain" and min(values) < 0:
        raise DataError(f"colour_gain must be >= 0 per channel, got {value!r}")
    return None if all(v == identity for v in values) else (values[0], values[1], values[2])


#: ``collect.camera`` keys (:func:`camera_settings`)
CAMERA_KEYS = ("scaling", "colour_gain", "colour_offset")


def camera_settings(camera: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """``collect.camera`` checked and normalised: ``{scaling, colour_gain, colour_offset}``
    with gains/offsets as ``[r, g, b]`` lists, or None for the default camera (every key
    null or the identity: ``scaling`` null or base.BASE_CONFIG's 2.5 px/m, gain 1, offset 0),
    so a default collection's manifest is what it was before cameras existed.

    ``scaling`` is highway-env's render zoom (pixels per metre of the 128 x 128 screen) and
    goes to the scenario env's config at collection only; ``colour_*`` go to the
    :class:`StepRecorder`. The stored image size stays ``collect.recorder.image_size``.
    """
    if not camera:
        return None
    camera = dict(camera)
    unknown = sorted(set(camera) - set(CAMERA_KEYS))
    if unknown:
        raise DataError(f"collect.camera has unknown keys {unknown}; it takes {list(CAMERA_KEYS)}.")
    scaling = camera.get("scaling")
    if scaling is not None:
        scaling = float(scaling)
        if not np.isfinite(scaling) or scaling <= 0:
            raise DataError(f"collect.camera.scaling must be > 0 px/m, got {camera['scaling']!r}")
        if scaling == float(BASE_CONFIG["scaling"]):
            scaling = None
    gain = _rgb(camera.get("colour_gain"), "colour_gain", 1.0)
    offset = _rgb(camera.get("colour_offset"), "colour_offset", 0.0)
    if scaling is None and gain is None and offset is None:
        return None
    return {
        "scaling": scaling,
        "colour_gain": None if gain is None else list(gain),
        "colour_offset": None if offset is None else list(offset),
    }


def check_sensors(sensors: Any, key: str = "collect.sensors") -> tuple[str, ...]:
    """``sensors`` as a tuple of known sensor names (:data:`SENSORS`), or a DataError listing
    them."""
    if isinstance(sensors, str):
        sensors = [sensors]
    names = tuple(str(s) for s in (sensors or ()))
    unknown = [s for s in names if s not in SENSORS]
    if unknown or not names:
        what = f"names unknown sensor(s) {unknown}" if unknown else "names no sensor"
        raise DataError(f"{key} {what}; the known sensors are {list(SENSORS)}.")
    return tuple(dict.fromkeys(names))  # duplicates dropped, order kept


def collection_sensors(sensors: Any) -> tuple[str, ...]:
    """``collect.sensors`` checked: ``topdown`` must be among them (every dataset stores the
    ``image`` field); None means the default, :data:`DEFAULT_SENSORS`."""
    names = DEFAULT_SENSORS if sensors is None else check_sensors(sensors)
    if "topdown" not in names:
        raise DataError(
            f"collect.sensors={list(names)} must include topdown: every dataset stores the "
            f"top-down image (STEP_FIELDS['image']); write collect.sensors=[topdown,"
            f"{','.join(n for n in names if n != 'topdown')}]."
        )
    return names


def front_settings(front: Any, image_size: int | Sequence[int] = 64) -> dict[str, Any]:
    """``collect.front`` (None or keyword arguments of :class:`~drivelab.sim.camera.FrontCamera`)
    checked and completed: every camera argument, ``size`` defaulting to ``image_size``, as
    plain data (what the manifest's ``collection.front`` and a checkpoint's
    ``spec.sensor_settings`` record)."""
    given = dict(front or {})
    known = [p for p in inspect.signature(FrontCamera).parameters]
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise DataError(f"collect.front has unknown keys {unknown}; FrontCamera takes {known}.")
    given.setdefault("size", image_size)
    try:
        return FrontCamera(**given).settings
    except (TypeError, ValueError) as exc:
        raise DataError(f"collect.front={given} is not a valid front camera: {exc}") from exc


def sensor_recorder(spec: Any) -> dict[str, Any]:
    """:class:`StepRecorder` keyword arguments that render what a model with DataSpec ``spec``
    sees: its sensor only (``sensors``), and for ``front`` the camera of its dataset
    (``spec.sensor_settings``, saved in the checkpoint). Closed-loop evaluation uses this."""
    sensor = getattr(spec, "sensor", "topdown") if spec is not None else "topdown"
    if sensor == "topdown":
        return {}
    if sensor == "front":
        settings = getattr(spec, "sensor_settings", None)
        if not settings:
            raise DataError(
                "This model sees the front camera (data.spec.sensor=front) but carries no camera "
                "settings (spec.sensor_settings): it was not trained through "
                "drivelab.data.episodes.EpisodeSource, which copies them from the dataset's "
                "manifest. Train it on a dataset collected with collect.sensors=[topdown,front]."
            )
        return {"sensors": ("front",), "front": dict(settings)}
    check_sensors([sensor], "data.spec.sensor")
    raise DataError(f"no recorder for sensor {sensor!r}")


# ---------------------------------------------------------------------- episodes


def stack_steps(steps: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stack per-step records into the ``[T, ...]`` arrays of STEP_FIELDS."""
    if not steps:
        raise DataError("an episode needs at least one recorded step")
    keys = [*STEP_FIELDS, *(k for k in OPTIONAL_STEP_FIELDS if k in steps[0])]
    out = {k: np.stack([np.asarray(s[k]) for s in steps]) for k in keys}
    check_steps(out)
    return out


def _rank(spec: str) -> int:
    match = re.match(r"\s*\[([^\]]*)\]", spec)
    if not match:
        raise ValueError(f"STEP_FIELDS shape spec without [..]: {spec!r}")
    return len(match.group(1).split(","))


def check_steps(arrays: Mapping[str, np.ndarray]) -> None:
    """Raise :class:`DataError` unless ``arrays`` has exactly the STEP_FIELDS keys (plus any
    OPTIONAL_STEP_FIELDS), dtypes and ranks, one common ``T`` and :data:`BEV_CHANNELS` bev
    channels."""
    fields = {**STEP_FIELDS, **{k: v for k, v in OPTIONAL_STEP_FIELDS.items() if k in arrays}}
    missing, extra = set(STEP_FIELDS) - set(arrays), set(arrays) - set(fields)
    if missing or extra:
        raise DataError(
            f"episode arrays do not match STEP_FIELDS: missing {sorted(missing)}, "
            f"unexpected {sorted(extra)}"
        )
    lengths = {k: np.shape(v)[0] if np.ndim(v) else None for k, v in arrays.items()}
    bad = []
    for key, (spec, dtype) in fields.items():
        arr = np.asarray(arrays[key])
        if arr.dtype != np.dtype(dtype):
            bad.append(f"{key} dtype {arr.dtype} (want {dtype})")
        if arr.ndim != _rank(spec):
            bad.append(f"{key} shape {list(arr.shape)} (want {spec.split(']')[0]}])")
    if len(set(lengths.values())) != 1:
        bad.append(f"different T per field {lengths}")
    bev = np.asarray(arrays["bev"])
    if bev.ndim == 4 and bev.shape[1] != len(BEV_CHANNELS):
        bad.append(
            f"bev has {bev.shape[1]} channels (want {len(BEV_CHANNELS)}: {', '.join(BEV_CHANNELS)})"
        )
    if np.asarray(arrays["image"]).ndim == 4 and np.shape(arrays["image"])[1] != 3:
        bad.append(f"image has {np.shape(arrays['image'])[1]} channels (want 3, RGB)")
    if bad:
        raise DataError("episode arrays do not match STEP_FIELDS: " + "; ".join(bad))


def _future_index(t_len: int, horizon: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    if horizon < 1 or step < 1:
        raise ValueError(f"horizon and step must be >= 1, got {horizon}, {step}")
    idx = np.arange(t_len)[:, None] + step * np.arange(1, horizon + 1)[None, :]  # [T, H]
    return np.minimum(idx, t_len - 1), idx < t_len


def future_waypoints(
    poses: np.ndarray, horizon: int = 4, step: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Waypoint labels from a pose log: ``poses [T, 3]`` (x, y, heading; world, 10 Hz) ->
    ``waypoints [T, H, 2]`` (ego frame of step t: x forward, y left) and ``mask [T, H]``.

    Waypoint k of step t is the pose at ``t + (k + 1) * step``: with the 10 Hz log and
    ``step=5`` that is 2 Hz, 0.5 s apart (TEX-Drive Sec. 4.1, 4 steps). Past the end of the
    episode the mask is False and the last pose is repeated (a standing-still label, never a
    jump to the origin).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] < 3 or not len(poses):
        raise DataError(f"poses must be [T, 3] (x, y, heading) with T >= 1, got {poses.shape}")
    idx, mask = _future_index(len(poses), horizon, step)
    wp = world_to_ego(poses[idx, :2], poses[:, None, :2], poses[:, 2:3])
    return wp.astype(np.float32), mask


def future_neighbours(
    neighbours: np.ndarray,
    poses: np.ndarray,
    horizon: int = 4,
    step: int = 5,
    width: float = DEFAULT_WIDTH,
) -> np.ndarray:
    """Logged neighbours at each label time, in the ego frame of step t: ``[T, H, M, 6]``
    (present, x, y, heading, length, width; :data:`FUTURE_NEIGHBOUR_FIELDS`).

    Row ``[t, k]`` holds the neighbours logged at ``t + (k + 1) * step`` (the time of waypoint
    k), so a predicted trajectory can be checked for collisions against where the other cars
    really were. Past the episode end ``present`` is 0. Heading is relative to the ego heading
    at t, + = left. The log does not store widths; ``width`` (highway-env's 2 m) is used.
    """
    nb = np.asarray(neighbours, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    if nb.ndim != 3 or nb.shape[0] != len(poses) or nb.shape[2] < len(NEIGHBOUR_FIELDS):
        raise DataError(
            f"neighbours must be [T, M, {len(NEIGHBOUR_FIELDS)}] with the poses' T, "
            f"got {nb.shape} and poses {poses.shape}"
        )
    idx, mask = _future_index(len(poses), horizon, step)
    fut = nb[idx]  # [T, H, M, 7]
    xy = world_to_ego(fut[..., 1:3], poses[:, None, None, :2], poses[:, 2, None, None])
    out = np.zeros(fut.shape[:3] + (len(FUTURE_NEIGHBOUR_FIELDS),), dtype=np.float32)
    out[..., 0] = fut[..., 0] * mask[..., None]
    out[..., 1:3] = xy
    out[..., 3] = -_wrap(fut[..., 5] - poses[:, 2, None, None])
    out[..., 4] = fut[..., 6]
    out[..., 5] = width
    out[out[..., 0] == 0] = 0.0
    return out
