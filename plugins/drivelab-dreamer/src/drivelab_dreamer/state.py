"""Think2Drive's RL state pieces (Sec. 5 and Table 5; docs/think2drive-env.md): ``rl.state.bev``.

A ``drivelab.states`` entry point: :class:`BEVHistory` adds ``bev``, the semantic BEV of
:class:`drivelab.sim.bev.BEVRasterizer`, static channels (:data:`STATIC_CHANNELS`) once and
dynamic ones (:data:`DYNAMIC_CHANNELS`) at the current and the ``history - 1`` previous policy
steps, all in the current ego frame, and ``ego_history``: the ego speed and the applied action
at the ``previous`` last policy steps.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivelab.rl.observation import SPEED_SCALE, EnvConfigError, road_users
from drivelab.runs import to_plain
from drivelab.schema import BEV_CHANNELS
from drivelab.sim.bev import BEVRasterizer, box_arrays

#: BEV channels drawn once, at the current step (in this order, the first of ``bev``)
STATIC_CHANNELS = ("drivable", "lane_lines", "ego", "route")
#: BEV channels drawn at every history step (this order within a step, oldest step first)
DYNAMIC_CHANNELS = ("vehicles", "signal")
#: ``ego_history`` features per previous policy step
EGO_HISTORY_FEATURES = ("speed", "acc", "steer")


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
        bev = to_plain(bev)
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


@dataclasses.dataclass
class _Frame:
    """The dynamic scene at one policy step: its control step, the road users' boxes
    (world centres ``[N, 2]``, headings ``[N]``, half length and width ``[N, 2]``:
    :func:`drivelab.sim.bev.box_arrays`), signals and the ego speed."""

    step: int
    xy: np.ndarray
    heading: np.ndarray
    half: np.ndarray
    signals: list[Any]
    speed: float


class _HistoryRasterizer(BEVRasterizer):
    """The BEV rasterizer plus the dynamic channels of recorded frames drawn in another
    (the current) ego pose: the same box and stop-line drawing as the live frame."""

    def dynamic(
        self, frames: list[_Frame], road: Any, pos: np.ndarray, heading: float
    ) -> np.ndarray:
        """``uint8 [len(frames), len(DYNAMIC_CHANNELS), H, W]`` of ``frames`` seen from
        ``(pos, heading)``, the boxes of all frames tested at once."""
        return self.dynamic_batch([(frames, road, pos, heading)])[0]

    def dynamic_batch(
        self, scenes: Sequence[tuple[list[_Frame], Any, np.ndarray, float]]
    ) -> list[np.ndarray]:
        """:meth:`dynamic` of several ``(frames, road, pos, heading)`` (the envs of one
        lockstep step), the boxes of all their frames tested at once."""
        d, hw = len(DYNAMIC_CHANNELS), self.height * self.width
        sizes = [len(frames) for frames, *_ in scenes]
        out = np.zeros((sum(sizes), d, hw), np.uint8)
        frames = [f for fr, *_ in scenes for f in fr]
        cs = [(math.cos(h), math.sin(h)) for *_, h in scenes]
        if frames:
            counts = [len(f.heading) for f in frames]
            index = np.repeat(np.arange(len(frames)), counts)
            if len(scenes) == 1:  # one pose for all boxes
                pos, heading = np.asarray(scenes[0][2], np.float64), scenes[0][3]
                c, s = cs[0]
                pose = pos, heading, c, s
            else:  # each box's pose: its scene's
                scene = np.repeat(np.repeat(np.arange(len(scenes)), sizes), counts)
                pos = np.array([np.asarray(p, np.float64) for _, _, p, _ in scenes])
                heading = np.array([h for *_, h in scenes], dtype=np.float64)
                c, s = np.array(cs).T
                pose = pos[scene], heading[scene], c[scene], s[scene]
            self.fill_boxes_posed(
                out[:, DYNAMIC_CHANNELS.index("vehicles")],
                np.concatenate([f.xy for f in frames]).reshape(-1, 2),
                np.concatenate([f.heading for f in frames]),
                np.concatenate([f.half for f in frames]).reshape(-1, 2),
                index,
                *pose,
            )
        signal = DYNAMIC_CHANNELS.index("signal")
        result, first = [], 0
        for (fr, road, pos_k, _), (c_k, s_k), size in zip(scenes, cs, sizes, strict=True):
            for f, frame in enumerate(fr):
                if frame.signals:
                    scene_ns = SimpleNamespace(signals=lambda x=frame: x.signals, road=road)
                    self.draw_signals(out[first + f, signal], scene_ns, pos_k, c_k, s_k)
            result.append(out[first : first + size].reshape(size, d, self.height, self.width))
            first += size
        return result


_STATIC_IDX = [BEV_CHANNELS.index(c) for c in STATIC_CHANNELS]
_DYNAMIC_IDX = [BEV_CHANNELS.index(c) for c in DYNAMIC_CHANNELS]


class BEVHistory:
    """The ``bev`` piece of the RL state (:class:`drivelab.rl.observation.StatePiece`).

    Args:
        options: ``rl.state.bev`` (:class:`BEVSpec`'s keys) or a :class:`BEVSpec`.
        every: control steps per policy step (the env's ``action_repeat``): the BEV history
            and ``ego_history`` are kept at policy steps, the steps a policy observes; only
            the current frame is rasterised, past ones redraw recorded boxes.
    """

    def __init__(self, options: Mapping[str, Any] | BEVSpec, every: int = 1):
        self.spec = options if isinstance(options, BEVSpec) else BEVSpec.parse(options)
        self.every = int(every)
        self.rasterizer = _HistoryRasterizer(
            size=self.spec.size, resolution=self.spec.resolution, ahead=self.spec.ahead
        )
        self.frames: deque[_Frame] = deque(maxlen=self.spec.history)
        self.actions: deque[np.ndarray] = deque(maxlen=self.spec.previous)
        self.steps = 0
        self.shapes = {
            "bev": (self.spec.channels, *self.spec.size),
            "ego_history": (self.spec.previous * len(EGO_HISTORY_FEATURES),),
        }
        #: ``bev`` is uint8 (0/128/255, as the rasterizer draws)
        self.dtypes = {"bev": np.uint8, "ego_history": np.float32}

    def reset(self, env: Any) -> None:
        self.steps = 0
        self.frames.clear()
        self.actions.clear()
        self._record_frame(env)

    def tick(self, env: Any) -> None:
        """After one control step: a BEV frame every ``every`` steps (a policy step)."""
        self.steps += 1
        if self.steps % self.every == 0:
            self._record_frame(env)

    def record_action(self, action: Any) -> None:
        """The action ``[acc, steer]`` applied at this policy step (clipped to [-1, 1]), with
        the ego speed the policy saw when it chose it (``ego_history``)."""
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(2), -1.0, 1.0)
        speed = self.frames[-1].speed / SPEED_SCALE if self.frames else 0.0
        self.actions.append(np.array([speed, a[0], a[1]], dtype=np.float32))

    def _record_frame(self, env: Any) -> None:
        self.frames.append(self._frame(env))

    def _frame(self, env: Any) -> _Frame:
        """The dynamic scene of ``env`` now (copies: the simulator moves on)."""
        u = env.unwrapped
        xy, hv, half = box_arrays(road_users(u))
        signals = u.signals() if callable(getattr(u, "signals", None)) else []
        signals = [dataclasses.replace(sig) for sig in signals]
        return _Frame(self.steps, xy, hv, half, signals, float(u.vehicle.speed))

    def observe(self, env: Any) -> dict[str, np.ndarray]:
        return BEVHistory.observe_batch([self], [env])[0]

    @staticmethod
    def observe_batch(pieces: Sequence[BEVHistory], envs: Sequence[Any]) -> list[dict]:
        """:meth:`observe` of several pieces, each in its own env (the lockstep envs of
        evaluation): the static channels of all envs rasterised in one pass and the boxes of
        all their frames tested at once; each result equals its piece's own :meth:`observe`.
        Pieces of different specs are observed one at a time."""
        lead = pieces[0]
        if any(p.spec != lead.spec for p in pieces[1:]):
            return [
                BEVHistory.observe_batch([p], [env])[0] for p, env in zip(pieces, envs, strict=True)
            ]
        raster = lead.rasterizer
        # the static channels (the current step)
        static = raster.render_batch(envs, dynamic=False)
        scenes = []
        for p, env in zip(pieces, envs, strict=True):
            ego = env.unwrapped.vehicle
            pos, heading = np.asarray(ego.position, dtype=np.float64), float(ego.heading)
            past = [f for f in p.frames if f.step < p.steps]
            keep = p.spec.history - 1
            past = past[max(0, len(past) - keep) :] if keep > 0 else []
            # the past frames and the live one (its signals live, as the rasterizer draws them)
            live = p._frame(env)
            live.signals = []
            scenes.append(([*past, live], env.unwrapped.road, pos, heading))
        drawn_all = raster.dynamic_batch(scenes)
        signal = DYNAMIC_CHANNELS.index("signal")
        out = []
        for k, (p, env) in enumerate(zip(pieces, envs, strict=True)):
            drawn = drawn_all[k]
            pos, heading = scenes[k][2], scenes[k][3]
            c, s = math.cos(heading), math.sin(heading)
            raster.draw_signals(drawn[-1, signal].reshape(-1), env.unwrapped, pos, c, s)
            missing = p.spec.history - len(drawn)
            bev = np.concatenate([static[k][_STATIC_IDX], *([drawn[0]] * missing), *drawn])
            out.append({"bev": bev, "ego_history": p._ego_history()})
        return out

    def _ego_history(self) -> np.ndarray:
        """``float32 [previous * 3]``: (speed / SPEED_SCALE, acc, steer) per previous policy
        step, oldest first; zeros before the episode start."""
        out = np.zeros((self.spec.previous, len(EGO_HISTORY_FEATURES)), dtype=np.float32)
        if self.actions:
            out[self.spec.previous - len(self.actions) :] = np.stack(list(self.actions))
        return out.reshape(-1)
