"""The RL state of one scenario env, read from the simulator.

Fields (:data:`drivelab.contracts.OBSERVATION_FIELDS`): ``ego`` and ``goal`` as the imitation
data normalises them (:func:`drivelab.schema.ego_goal_vectors`), ``neighbours``: the M
nearest vehicles inside the scenario's region of interest (its ``roi`` config key: lateral and
longitudinal half-widths in the ego frame, STF-SAC's "range of interest"), and ``tracks``:
the past :data:`~drivelab.schema.TRACK_IN` samples (one every ``TRACK_STEPS`` control
steps) of the ego and those neighbours, in the ego frame now (:mod:`drivelab.data.tracks`),
what a trajectory predictor reads (:mod:`drivelab.rl.envs` adds its ``predictions``).

With ``bev`` (Think2Drive's state, Sec. 5 and Table 5; docs/think2drive-env.md) it adds
``bev``: the semantic BEV of :class:`drivelab.sim.bev.BEVRasterizer`, static channels
(:data:`STATIC_CHANNELS`) once and dynamic ones (:data:`DYNAMIC_CHANNELS`) at the current
and the ``history - 1`` previous policy steps, all in the current ego frame, and
``ego_history``: the ego speed and the applied action at the ``previous`` last policy steps.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from drivelab.data.tracks import to_target_frame
from drivelab.errors import CompositionError
from drivelab.schema import (
    BEV_CHANNELS,
    EGO_DIM,
    EGO_FIELDS,
    EGO_SCALE,
    GOAL_DIM,
    NEIGHBOUR_SCALE,
    TRACK_FEATURES,
    TRACK_IN,
    TRACK_STEPS,
    ego_goal_vectors,
)
from drivelab.sim.base import world_to_ego
from drivelab.sim.bev import BEVRasterizer
from drivelab.sim.record import StepRecorder

#: region of interest (lateral, longitudinal half-widths, m) of a scenario without a ``roi`` key
DEFAULT_ROI = (12.0, 60.0)
#: BEV channels drawn once, at the current step (in this order, the first of ``bev``)
STATIC_CHANNELS = ("drivable", "lane_lines", "ego", "route")
#: BEV channels drawn at every history step (this order within a step, oldest step first)
DYNAMIC_CHANNELS = ("vehicles", "signal")
#: ``ego_history`` features per previous policy step
EGO_HISTORY_FEATURES = ("speed", "acc", "steer")
#: divide the ego speed (m/s) by this in ``ego_history`` (the ``ego`` vector's speed scale)
SPEED_SCALE = float(EGO_SCALE[EGO_FIELDS.index("speed")])


class EnvConfigError(CompositionError, ValueError):
    """An RL environment setting (``rl.state``, ``rl.reward``, ``rl.scenario_sampling``) is
    invalid: a ValueError for library callers, a drivelab error (one paragraph) for the CLI."""


def plain(value: Any) -> Any:
    """A config value as plain Python (an OmegaConf node -> dict/list), for checks and pickling."""
    if isinstance(value, (DictConfig, ListConfig)):
        return OmegaConf.to_container(value, resolve=True)
    return value


@dataclasses.dataclass(frozen=True)
class BEVSpec:
    """The stacked-history BEV of the RL state (``rl.state.bev``; docs/think2drive-env.md).

    Args:
        size: raster pixels, an int (square) or ``[H, W]``. 32 at 2 m/px covers what the
            dataset's 64 x 64 BEV at 1 m/px covers, at a quarter of the pixels (a CPU world
            model; Think2Drive's 128 x 128 is ``size=128, resolution=0.5``).
        resolution: metres per pixel.
        ahead: metres from the ego centre to the top edge (48: the dataset BEV's, 16 m behind).
        history: T, the dynamic channels' steps: the current and T-1 previous policy steps
            (Think2Drive's Table 5: 4).
        previous: the policy steps of ``ego_history`` (speed and action at each).
    """

    size: tuple[int, int] = (32, 32)
    resolution: float = 2.0
    ahead: float = 48.0
    history: int = 4
    previous: int = 4

    @classmethod
    def parse(cls, bev: Mapping[str, Any]) -> BEVSpec:
        """Validate ``rl.state.bev`` (raises :class:`EnvConfigError` saying what to fix)."""
        bev = plain(bev)
        if not isinstance(bev, Mapping):
            raise EnvConfigError(
                f"rl.state.bev must be a mapping such as {{size: 32, resolution: 2.0, "
                f"ahead: 48.0, history: 4, previous: 4}}, got {bev!r}"
            )
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(bev) - set(fields))
        if unknown:
            raise EnvConfigError(f"rl.state.bev has unknown keys {unknown}; valid keys: {fields}")
        kw = {k: bev[k] for k in fields if k in bev and bev[k] is not None}
        size = kw.get("size", cls.size)
        sizes = [size, size] if isinstance(size, (int, np.integer)) else list(size)
        if len(sizes) != 2 or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1 for v in sizes
        ):
            raise EnvConfigError(
                f"rl.state.bev.size={size!r}: give a positive pixel count (e.g. 32) or [H, W]"
            )
        kw["size"] = (int(sizes[0]), int(sizes[1]))
        for key in ("resolution", "ahead"):
            if key in kw:
                try:
                    kw[key] = float(kw[key])
                except (TypeError, ValueError):
                    raise EnvConfigError(
                        f"rl.state.bev.{key}={kw[key]!r} must be a number (metres)"
                    ) from None
        for key in ("history", "previous"):
            if key in kw:
                v = kw[key]
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                    raise EnvConfigError(
                        f"rl.state.bev.{key}={v!r} must be an integer >= 1 (policy steps)"
                    )
                kw[key] = int(v)
        spec = cls(**kw)
        if not (math.isfinite(spec.resolution) and spec.resolution > 0):
            raise EnvConfigError(
                f"rl.state.bev.resolution={spec.resolution} must be > 0 (metres per pixel)"
            )
        extent = spec.size[0] * spec.resolution
        if not 0 <= spec.ahead <= extent:
            raise EnvConfigError(
                f"rl.state.bev.ahead={spec.ahead} m must lie within the raster's {extent} m "
                f"(size[0] x resolution); lower it or enlarge the raster"
            )
        return spec

    @property
    def channels(self) -> int:
        return len(STATIC_CHANNELS) + len(DYNAMIC_CHANNELS) * self.history


def _others(u: Any) -> list[Any]:
    """Every other road user: vehicles, and solid static objects (obstacles) at rest."""
    ego = u.vehicle
    others = [v for v in u.road.vehicles if v is not ego]
    return others + [o for o in getattr(u.road, "objects", []) if getattr(o, "solid", True)]


@dataclasses.dataclass
class _Box:
    """A road user's pose and size at one policy step (what the BEV's box test reads)."""

    position: np.ndarray
    heading: float
    LENGTH: float  # highway-env's attribute names for a road object's size
    WIDTH: float


@dataclasses.dataclass
class _Frame:
    """The dynamic scene at one policy step: its control step, boxes, signals, ego speed."""

    step: int
    boxes: list[_Box]
    signals: list[Any]
    speed: float


class _HistoryRasterizer(BEVRasterizer):
    """The BEV rasterizer plus the dynamic channels of a recorded frame drawn in another
    (the current) ego pose: the same box and stop-line drawing as the live frame."""

    def dynamic(self, frame: _Frame, road: Any, pos: np.ndarray, heading: float) -> np.ndarray:
        """``uint8 [len(DYNAMIC_CHANNELS), H, W]`` of ``frame`` seen from ``(pos, heading)``."""
        out = np.zeros((len(DYNAMIC_CHANNELS), self.height * self.width), dtype=np.uint8)
        self._draw_boxes(out[DYNAMIC_CHANNELS.index("vehicles")], frame.boxes, pos, heading)
        scene = SimpleNamespace(signals=lambda: frame.signals, road=road)
        c, s = math.cos(heading), math.sin(heading)
        self._draw_signals(out[DYNAMIC_CHANNELS.index("signal")], scene, pos, c, s)
        return out.reshape(len(DYNAMIC_CHANNELS), self.height, self.width)


_STATIC_IDX = [BEV_CHANNELS.index(c) for c in STATIC_CHANNELS]
_DYNAMIC_IDX = [BEV_CHANNELS.index(c) for c in DYNAMIC_CHANNELS]


class StateBuilder:
    """One env's state: :meth:`reset` at an episode start, :meth:`tick` after every control
    step (it samples the tracks every ``TRACK_STEPS`` steps), :meth:`observe` for the state,
    and with ``bev`` :meth:`record_action` once per policy step with the action applied.

    A neighbour with fewer than ``TRACK_IN`` samples (it just came into view, or the episode
    just started) has its track extended backwards at its earliest velocity (constant-velocity
    back-extrapolation), so every present node has a complete input track.

    Args:
        neighbours: M, the neighbour rows.
        roi: region of interest (lateral, longitudinal half-widths, m); None: the scenario's.
        bev: None (the state above, unchanged) or ``rl.state.bev`` (:class:`BEVSpec`'s keys):
            adds ``bev`` and ``ego_history``.
        every: control steps per policy step (the env's ``action_repeat``): the BEV history
            and ``ego_history`` are kept at policy steps, the steps a policy observes; only
            the current frame is rasterised, past ones redraw recorded boxes.
    """

    def __init__(
        self,
        neighbours: int = 8,
        roi: tuple[float, float] | None = None,
        bev: Mapping[str, Any] | BEVSpec | None = None,
        every: int = 1,
    ):
        if int(neighbours) < 1:
            raise ValueError(f"neighbours={neighbours}: the state needs at least 1 neighbour row")
        if isinstance(every, bool) or int(every) < 1:
            raise EnvConfigError(
                f"every={every}: the policy step must span >= 1 control step (action_repeat)"
            )
        self.m = int(neighbours)
        self.roi = None if roi is None else (float(roi[0]), float(roi[1]))
        self.history: deque[dict[int, np.ndarray]] = deque(maxlen=TRACK_IN)
        self.steps = 0
        self.every = int(every)
        self.bev = bev if bev is None or isinstance(bev, BEVSpec) else BEVSpec.parse(bev)
        if self.bev is not None:
            self.rasterizer = _HistoryRasterizer(
                size=self.bev.size, resolution=self.bev.resolution, ahead=self.bev.ahead
            )
            self.frames: deque[_Frame] = deque(maxlen=self.bev.history)
            self.actions: deque[np.ndarray] = deque(maxlen=self.bev.previous)

    @classmethod
    def from_config(
        cls,
        state: Mapping[str, Any] | None,
        neighbours: int = 8,
        every: int = 1,
        roi: tuple[float, float] | None = None,
    ) -> StateBuilder:
        """The builder of ``rl.state`` (None or ``{bev: {...}}``; None/absent bev: today's)."""
        state = plain(state)
        if state is None:
            state = {}
        if not isinstance(state, Mapping):
            raise EnvConfigError(
                f"rl.state must be a mapping such as {{bev: {{...}}}}, got {state!r}"
            )
        unknown = sorted(set(state) - {"bev"})
        if unknown:
            raise EnvConfigError(f"rl.state has unknown keys {unknown}; valid keys: ['bev']")
        return cls(neighbours=neighbours, roi=roi, bev=state.get("bev"), every=every)

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        shapes: dict[str, tuple[int, ...]] = {
            "ego": (EGO_DIM,),
            "goal": (GOAL_DIM,),
            "neighbours": (self.m, 1 + len(TRACK_FEATURES)),
            "tracks": (self.m + 1, TRACK_IN, len(TRACK_FEATURES)),
        }
        if self.bev is not None:
            shapes["bev"] = (self.bev.channels, *self.bev.size)
            shapes["ego_history"] = (self.bev.previous * len(EGO_HISTORY_FEATURES),)
        return shapes

    @property
    def dtypes(self) -> dict[str, type]:
        """Each field's numpy dtype: ``bev`` is uint8 (0/128/255, as the rasterizer draws)."""
        return {k: (np.uint8 if k == "bev" else np.float32) for k in self.shapes}

    def reset(self, env: Any) -> None:
        self.history.clear()
        self.steps = 0
        self._sample(env)
        if self.bev is not None:
            self.frames.clear()
            self.actions.clear()
            self._record_frame(env)

    def tick(self, env: Any) -> None:
        """After one control step: a track sample every ``TRACK_STEPS`` steps, a BEV frame
        every ``every`` steps (a policy step)."""
        self.steps += 1
        if self.steps % TRACK_STEPS == 0:
            self._sample(env)
        if self.bev is not None and self.steps % self.every == 0:
            self._record_frame(env)

    def record_action(self, action: Any) -> None:
        """The action ``[acc, steer]`` applied at this policy step (clipped to [-1, 1]), with
        the ego speed the policy saw when it chose it (``ego_history``). No-op without bev."""
        if self.bev is None:
            return
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(2), -1.0, 1.0)
        speed = self.frames[-1].speed / SPEED_SCALE if self.frames else 0.0
        self.actions.append(np.array([speed, a[0], a[1]], dtype=np.float32))

    def _sample(self, env: Any) -> None:
        u = env.unwrapped
        users = [u.vehicle, *_others(u)]
        self.history.append(
            {id(v): np.array([*v.position, *v.velocity], dtype=np.float64) for v in users}
        )

    def _record_frame(self, env: Any) -> None:
        u = env.unwrapped
        boxes = [
            _Box(np.array(o.position, dtype=np.float64), float(o.heading), o.LENGTH, o.WIDTH)
            for o in _others(u)
        ]
        signals = u.signals() if callable(getattr(u, "signals", None)) else []
        signals = [dataclasses.replace(sig) for sig in signals]
        self.frames.append(_Frame(self.steps, boxes, signals, float(u.vehicle.speed)))

    def _track(self, key: int, now: np.ndarray) -> np.ndarray:
        """``[TRACK_IN, 4]`` world samples of one road user, oldest first (back-extrapolated;
        ``now``, its state at this step, stands in where it was never sampled)."""
        seen = [h[key] for h in self.history if key in h] or [now]
        dt = TRACK_STEPS * 0.1
        first = seen[0]
        missing = TRACK_IN - len(seen)
        back = [
            np.array([*(first[:2] - first[2:] * dt * k), *first[2:]]) for k in range(missing, 0, -1)
        ]
        return np.stack(back + seen)

    def observe(self, env: Any) -> dict[str, np.ndarray]:
        u = env.unwrapped
        ego = u.vehicle
        roi = self.roi or tuple(u.config.get("roi") or DEFAULT_ROI)
        ego_xy, heading = np.asarray(ego.position, dtype=np.float64), float(ego.heading)
        goal_xy = world_to_ego(np.asarray(u.goal_position(), dtype=np.float64), ego_xy, heading)
        ego_v, goal_v = ego_goal_vectors(StepRecorder.ego_state(env), u.command(), goal_xy)
        others = _others(u)
        neighbours = np.zeros((self.m, 1 + len(TRACK_FEATURES)), dtype=np.float32)
        tracks = np.zeros((self.m + 1, TRACK_IN, len(TRACK_FEATURES)), dtype=np.float32)
        users = [ego]
        if others:
            world = np.array([[*o.position, *o.velocity] for o in others], dtype=np.float64)
            rel = to_target_frame(world, ego_xy, heading)
            inside = (np.abs(rel[:, 1]) <= roi[0]) & (np.abs(rel[:, 0]) <= roi[1])
            idx = np.flatnonzero(inside)
            idx = idx[np.argsort(np.hypot(rel[idx, 0], rel[idx, 1]), kind="stable")][: self.m]
            neighbours[: len(idx), 0] = 1.0
            neighbours[: len(idx), 1:] = rel[idx] / np.asarray(NEIGHBOUR_SCALE, np.float32)
            users += [others[k] for k in idx]
        for row, v in enumerate(users):
            now = np.array([*v.position, *v.velocity], dtype=np.float64)
            tracks[row] = to_target_frame(self._track(id(v), now), ego_xy, heading)
        out = {"ego": ego_v, "goal": goal_v, "neighbours": neighbours, "tracks": tracks}
        if self.bev is not None:
            out["bev"] = self._bev(env, ego_xy, heading)
            out["ego_history"] = self._ego_history()
        return out

    def _bev(self, env: Any, pos: np.ndarray, heading: float) -> np.ndarray:
        """``uint8 [C_s + C_d * T, H, W]``: static channels, then the dynamic ones oldest step
        first; the current step rasterised live, the past ones from their recorded frames."""
        now = self.rasterizer(env)
        current = now[_DYNAMIC_IDX]
        past = [f for f in self.frames if f.step < self.steps]
        past = past[max(0, len(past) - (self.bev.history - 1)) :] if self.bev.history > 1 else []
        road = env.unwrapped.road
        drawn = [self.rasterizer.dynamic(f, road, pos, heading) for f in past]
        missing = self.bev.history - 1 - len(drawn)
        earliest = drawn[0] if drawn else current
        stack = [now[_STATIC_IDX], *([earliest] * missing), *drawn, current]
        return np.concatenate(stack, axis=0)

    def _ego_history(self) -> np.ndarray:
        """``float32 [previous * 3]``: (speed / SPEED_SCALE, acc, steer) per previous policy
        step, oldest first; zeros before the episode start."""
        out = np.zeros((self.bev.previous, len(EGO_HISTORY_FEATURES)), dtype=np.float32)
        if self.actions:
            out[self.bev.previous - len(self.actions) :] = np.stack(list(self.actions))
        return out.reshape(-1)
