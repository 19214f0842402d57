"""The RL state of one scenario env, read from the simulator.

Fields (:data:`drivelab.contracts.OBSERVATION_FIELDS`): ``ego`` and ``goal`` as the imitation
data normalises them (:func:`drivelab.schema.ego_goal_vectors`), ``neighbours``: the M
nearest vehicles inside the scenario's region of interest (its ``roi`` config key: lateral and
longitudinal half-widths in the ego frame, STF-SAC's "range of interest"), and ``tracks``:
the past :data:`~drivelab.schema.TRACK_IN` samples (one every ``TRACK_STEPS`` control
steps) of the ego and those neighbours, in the ego frame now (:mod:`drivelab.data.tracks`),
what a trajectory predictor reads (:mod:`drivelab.rl.envs` adds its ``predictions``).

Every other key of ``rl.state`` names a :class:`StatePiece` in the ``drivelab.states``
entry-point group, built with that key's options, whose fields the state then adds:
``bev`` (plugin drivelab-dreamer) is Think2Drive's stacked-history BEV and ego history
(Sec. 5 and Table 5; docs/think2drive-env.md).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from drivelab import registry
from drivelab.data.tracks import to_target_frame
from drivelab.errors import CompositionError
from drivelab.runs import to_plain
from drivelab.schema import (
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
from drivelab.sim.record import StepRecorder

#: region of interest (lateral, longitudinal half-widths, m) of a scenario without a ``roi`` key
DEFAULT_ROI = (12.0, 60.0)
#: the ``ego`` vector's speed scale (m/s): a state piece or a reward normalising a speed uses it
SPEED_SCALE = float(EGO_SCALE[EGO_FIELDS.index("speed")])


class EnvConfigError(CompositionError, ValueError):
    """An RL environment setting (``rl.state``, ``rl.reward``, ``rl.scenario_sampling``) is
    invalid: a ValueError for library callers, a drivelab error (one paragraph) for the CLI."""


def road_users(u: Any) -> list[Any]:
    """Every road user but the ego of the (unwrapped) env ``u``: vehicles, and solid static
    objects (obstacles) at rest."""
    ego = u.vehicle
    others = [v for v in u.road.vehicles if v is not ego]
    return others + [o for o in getattr(u.road, "objects", []) if getattr(o, "solid", True)]


class StatePiece(Protocol):
    """What a ``drivelab.states`` factory returns (called as ``factory(options, every=...)``
    with its ``rl.state`` key's options and the control steps per policy step): fields the
    state adds, kept up to date by the same calls as the builder's."""

    #: field -> shape, and field -> numpy dtype, of what :meth:`observe` returns
    shapes: dict[str, tuple[int, ...]]
    dtypes: dict[str, type]

    def reset(self, env: Any) -> None:
        """An episode starts (after the env's reset)."""

    def tick(self, env: Any) -> None:
        """After every control step."""

    def record_action(self, action: Any) -> None:
        """The action applied at this policy step."""

    def observe(self, env: Any) -> dict[str, np.ndarray]:
        """The piece's fields now."""


class StateBuilder:
    """One env's state: :meth:`reset` at an episode start, :meth:`tick` after every control
    step (it samples the tracks every ``TRACK_STEPS`` steps), :meth:`observe` for the state,
    and :meth:`record_action` once per policy step with the action applied (for the pieces
    that keep past actions).

    A neighbour with fewer than ``TRACK_IN`` samples (it just came into view, or the episode
    just started) has its track extended backwards at its earliest velocity (constant-velocity
    back-extrapolation), so every present node has a complete input track.

    Args:
        neighbours: M, the neighbour rows.
        roi: region of interest (lateral, longitudinal half-widths, m); None: the scenario's.
        pieces: ``{name: StatePiece}`` adding their fields (:meth:`from_config` builds them
            from ``rl.state``); none: the state above, unchanged.
        every: control steps per policy step (the env's ``action_repeat``), what the pieces
            were built for.
    """

    def __init__(
        self,
        neighbours: int = 8,
        roi: tuple[float, float] | None = None,
        pieces: Mapping[str, StatePiece] | None = None,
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
        self.pieces: dict[str, StatePiece] = dict(pieces or {})
        fields = list(self._base_shapes())
        for name, piece in self.pieces.items():
            clash = sorted(set(piece.shapes) & set(fields))
            if clash:
                raise EnvConfigError(f"rl.state.{name} adds fields {clash} the state already has")
            fields += list(piece.shapes)

    @classmethod
    def from_config(
        cls,
        state: Mapping[str, Any] | None,
        neighbours: int = 8,
        every: int = 1,
        roi: tuple[float, float] | None = None,
    ) -> StateBuilder:
        """The builder of ``rl.state``: None, or ``{name: options}`` with each name a
        ``drivelab.states`` piece (``bev: {...}``); a name set to None adds nothing."""
        state = to_plain(state)
        if state is None:
            state = {}
        if not isinstance(state, Mapping):
            raise EnvConfigError(
                f"rl.state must be a mapping such as {{bev: {{...}}}}, got {state!r}"
            )
        valid = registry.available(registry.STATES)
        unknown = sorted(set(state) - set(valid))
        if unknown:
            raise EnvConfigError(
                f"rl.state has unknown keys {unknown}; valid keys: {valid} (the installed "
                f"drivelab.states pieces; `python -m drivelab.plugins` lists them)"
            )
        pieces = {
            name: registry.get(registry.STATES, name)(options, every=every)
            for name, options in state.items()
            if options is not None
        }
        return cls(neighbours=neighbours, roi=roi, pieces=pieces, every=every)

    def _base_shapes(self) -> dict[str, tuple[int, ...]]:
        return {
            "ego": (EGO_DIM,),
            "goal": (GOAL_DIM,),
            "neighbours": (self.m, 1 + len(TRACK_FEATURES)),
            "tracks": (self.m + 1, TRACK_IN, len(TRACK_FEATURES)),
        }

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        shapes = self._base_shapes()
        for piece in self.pieces.values():
            shapes.update(piece.shapes)
        return shapes

    @property
    def dtypes(self) -> dict[str, type]:
        """Each field's numpy dtype: float32, or what its piece says (``bev``: uint8)."""
        dtypes: dict[str, type] = {k: np.float32 for k in self._base_shapes()}
        for piece in self.pieces.values():
            dtypes.update(piece.dtypes)
        return dtypes

    def reset(self, env: Any) -> None:
        self.history.clear()
        self.steps = 0
        self._sample(env)
        for piece in self.pieces.values():
            piece.reset(env)

    def tick(self, env: Any) -> None:
        """After one control step: a track sample every ``TRACK_STEPS`` steps; the pieces'
        own bookkeeping."""
        self.steps += 1
        if self.steps % TRACK_STEPS == 0:
            self._sample(env)
        for piece in self.pieces.values():
            piece.tick(env)

    def record_action(self, action: Any) -> None:
        """The action ``[acc, steer]`` applied at this policy step, for the pieces."""
        for piece in self.pieces.values():
            piece.record_action(action)

    def _sample(self, env: Any) -> None:
        u = env.unwrapped
        users = [u.vehicle, *road_users(u)]
        self.history.append(
            {id(v): np.array([*v.position, *v.velocity], dtype=np.float64) for v in users}
        )

    def _tracks(self, users: list[Any], now: np.ndarray) -> np.ndarray:
        """``[len(users), TRACK_IN, 4]`` world samples of road users, oldest first
        (back-extrapolated at the earliest velocity; ``now[row]``, a user's state at this
        step, stands in where it was never sampled)."""
        dt = TRACK_STEPS * 0.1
        out = np.empty((len(users), TRACK_IN, 4), dtype=np.float64)
        for row, v in enumerate(users):
            key = id(v)
            seen = [h[key] for h in self.history if key in h] or [now[row]]
            missing = TRACK_IN - len(seen)
            out[row, missing:] = seen
            if missing:
                first = seen[0]
                back = np.arange(missing, 0, -1)[:, None]
                out[row, :missing, :2] = first[:2] - first[2:] * dt * back
                out[row, :missing, 2:] = first[2:]
        return out

    def observe(self, env: Any) -> dict[str, np.ndarray]:
        return StateBuilder.observe_batch([self], [env])[0]

    @staticmethod
    def observe_batch(
        builders: Sequence[StateBuilder], envs: Sequence[Any]
    ) -> list[dict[str, np.ndarray]]:
        """:meth:`observe` of several builders, each in its own env (the lockstep envs of
        evaluation): a piece whose class has ``observe_batch(pieces, envs)`` (the BEV history)
        builds its fields of all envs in one pass; each state equals its builder's own
        :meth:`observe`."""
        if len(builders) == 1:  # one env (the training env): its own, leaner sums
            out = [builders[0]._observe_base(envs[0])]
        else:
            out = StateBuilder._observe_bases(builders, envs)
        lead = builders[0]
        names = list(lead.pieces)
        if any(list(b.pieces) != names for b in builders[1:]):  # mixed states: one at a time
            for b, env, state in zip(builders, envs, out, strict=True):
                for piece in b.pieces.values():
                    state.update(piece.observe(env))
            return out
        for name in names:
            pieces = [b.pieces[name] for b in builders]
            batch = getattr(type(pieces[0]), "observe_batch", None)
            if batch is not None and all(type(p) is type(pieces[0]) for p in pieces):
                fields = batch(pieces, envs)
            else:
                fields = [p.observe(env) for p, env in zip(pieces, envs, strict=True)]
            for state, f in zip(out, fields, strict=True):
                state.update(f)
        return out

    def _observe_base(self, env: Any) -> dict[str, np.ndarray]:
        """The fields of the state without its pieces'."""
        u = env.unwrapped
        ego = u.vehicle
        roi = self.roi or tuple(u.config.get("roi") or DEFAULT_ROI)
        ego_xy, heading = np.asarray(ego.position, dtype=np.float64), float(ego.heading)
        goal_xy = world_to_ego(np.asarray(u.goal_position(), dtype=np.float64), ego_xy, heading)
        ego_v, goal_v = ego_goal_vectors(StepRecorder.ego_state(env), u.command(), goal_xy)
        others = road_users(u)
        neighbours = np.zeros((self.m, 1 + len(TRACK_FEATURES)), dtype=np.float32)
        tracks = np.zeros((self.m + 1, TRACK_IN, len(TRACK_FEATURES)), dtype=np.float32)
        users = [ego]
        now = np.array([[*ego.position, *ego.velocity]], dtype=np.float64)
        if others:
            world = np.array([[*o.position, *o.velocity] for o in others], dtype=np.float64)
            rel = to_target_frame(world, ego_xy, heading)
            inside = (np.abs(rel[:, 1]) <= roi[0]) & (np.abs(rel[:, 0]) <= roi[1])
            idx = np.flatnonzero(inside)
            idx = idx[np.argsort(np.hypot(rel[idx, 0], rel[idx, 1]), kind="stable")][: self.m]
            neighbours[: len(idx), 0] = 1.0
            neighbours[: len(idx), 1:] = rel[idx] / np.asarray(NEIGHBOUR_SCALE, np.float32)
            users += [others[k] for k in idx]
            now = np.concatenate([now, world[idx]])
        # every user's track at once (to_target_frame works per sample)
        tracks[: len(users)] = to_target_frame(self._tracks(users, now), ego_xy, heading)
        return {"ego": ego_v, "goal": goal_v, "neighbours": neighbours, "tracks": tracks}

    @staticmethod
    def _observe_bases(
        builders: Sequence[StateBuilder], envs: Sequence[Any]
    ) -> list[dict[str, np.ndarray]]:
        """:meth:`_observe_base` of several envs: what the simulator says read per
        env, the frame changes, neighbour choice and track transforms of all envs at once
        (elementwise the same operations as one env's)."""
        n = len(builders)
        ego_raw, commands, goal_d, origin, cos_sin, rois = [], [], [], [], [], []
        others_all, world_all, env_of = [], [], []
        for k, (b, env) in enumerate(zip(builders, envs, strict=True)):
            u = env.unwrapped
            ego = u.vehicle
            rois.append(b.roi or tuple(u.config.get("roi") or DEFAULT_ROI))
            ego_xy, heading = np.asarray(ego.position, dtype=np.float64), float(ego.heading)
            origin.append(ego_xy)
            cos_sin.append((np.cos(heading), np.sin(heading)))
            goal_d.append(np.asarray(u.goal_position(), dtype=np.float64) - ego_xy)
            ego_raw.append(StepRecorder.ego_state(env))
            commands.append(u.command())
            others = road_users(u)
            others_all.append(others)
            world_all += [[*o.position, *o.velocity] for o in others]
            env_of += [k] * len(others)
        origin_a = np.array(origin).reshape(n, 2)
        c, s = (np.array(v, dtype=np.float64) for v in zip(*cos_sin, strict=True))
        # the goal in each ego frame (base.world_to_ego's sums)
        d = np.array(goal_d).reshape(n, 2)
        goal_xy = np.stack([c * d[:, 0] + s * d[:, 1], -(-s * d[:, 0] + c * d[:, 1])], axis=-1)
        ego_v, goal_v = ego_goal_vectors(np.stack(ego_raw), np.asarray(commands), goal_xy)
        sel_env = np.zeros(0, np.int64)
        sel_rank = sel_env
        rel = np.zeros((0, 4), np.float32)
        picked = np.zeros(0, np.int64)
        if world_all:
            world = np.array(world_all, dtype=np.float64)
            env_a = np.asarray(env_of, dtype=np.int64)
            rel = _to_frame(world, origin_a[env_a], c[env_a], s[env_a])
            roi = np.array(rois, dtype=np.float64).reshape(n, 2)[env_a]
            inside = (np.abs(rel[:, 1]) <= roi[:, 0]) & (np.abs(rel[:, 0]) <= roi[:, 1])
            cand = np.flatnonzero(inside)
            dist = np.hypot(rel[cand, 0], rel[cand, 1])
            # nearest first within each env (stable: ties keep the road's order)
            cand = cand[np.lexsort((dist, env_a[cand]))]
            first = np.searchsorted(env_a[cand], np.arange(n))
            rank = np.arange(len(cand)) - first[env_a[cand]]
            limit = np.array([b.m for b in builders])[env_a[cand]]
            keep = rank < limit
            picked, sel_env, sel_rank = cand[keep], env_a[cand][keep], rank[keep]
        starts = np.concatenate(([0], np.cumsum([len(o) for o in others_all])))
        users_all, track_env, track_row = [], [], []
        for k, (b, env) in enumerate(zip(builders, envs, strict=True)):
            ego = env.unwrapped.vehicle
            mine = picked[sel_env == k]
            users = [ego, *(others_all[k][j - starts[k]] for j in mine)]
            now = np.array([[*ego.position, *ego.velocity]], dtype=np.float64)
            if len(mine):
                now = np.concatenate([now, world[mine]])
            users_all.append(b._tracks(users, now))
            track_env += [k] * len(users)
            track_row += range(len(users))
        track_env_a = np.asarray(track_env, dtype=np.int64)
        moved = _to_frame(
            np.concatenate(users_all),
            origin_a[track_env_a][:, None],
            c[track_env_a][:, None],
            s[track_env_a][:, None],
        )
        out = []
        for k, b in enumerate(builders):
            neighbours = np.zeros((b.m, 1 + len(TRACK_FEATURES)), dtype=np.float32)
            tracks = np.zeros((b.m + 1, TRACK_IN, len(TRACK_FEATURES)), dtype=np.float32)
            mine = sel_env == k
            neighbours[sel_rank[mine], 0] = 1.0
            neighbours[sel_rank[mine], 1:] = rel[picked[mine]] / np.asarray(
                NEIGHBOUR_SCALE, np.float32
            )
            rows_k = track_env_a == k
            tracks[np.asarray(track_row)[rows_k]] = moved[rows_k]
            out.append(
                {"ego": ego_v[k], "goal": goal_v[k], "neighbours": neighbours, "tracks": tracks}
            )
        return out


def _to_frame(t: np.ndarray, origin: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """:func:`drivelab.data.tracks.to_target_frame` of rows with their own poses (``origin``
    ``[..., 2]``, ``c``, ``s``: cos and sin of each heading, broadcast against ``t[..., 0]``):
    the same sums, elementwise."""
    dx, dy = t[..., 0] - origin[..., 0], t[..., 1] - origin[..., 1]
    vx, vy = t[..., 2], t[..., 3]
    return np.stack(
        [c * dx + s * dy, s * dx - c * dy, c * vx + s * vy, s * vx - c * vy], axis=-1
    ).astype(np.float32)
