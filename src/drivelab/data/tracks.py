"""Vehicle tracks for trajectory prediction: the frame every predictor reads and writes.

A scene is V vehicles' (x, y, vx, vy) over time, node 0 the target; :func:`to_target_frame`
expresses world-frame tracks in the target's frame at one step (x forward, y left, as the
waypoints: :func:`drivelab.sim.base.world_to_ego`), the one convention shared by the
offline scenes cut from a dataset's neighbour log and the RL state built online
(:mod:`drivelab.rl.observation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivelab.schema import CONTROL_DT


def to_target_frame(tracks: np.ndarray, origin_xy: np.ndarray, heading: float) -> np.ndarray:
    """World tracks ``[..., 4]`` (x, y, vx, vy; highway-env frame, y right) -> the frame of the
    pose ``(origin_xy, heading)``: positions relative to the origin, velocities rotated the
    same way; x forward, y left."""
    t = np.asarray(tracks, dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    dx, dy = t[..., 0] - origin_xy[0], t[..., 1] - origin_xy[1]
    vx, vy = t[..., 2], t[..., 3]
    return np.stack(
        [c * dx + s * dy, s * dx - c * dy, c * vx + s * vy, s * vx - c * vy], axis=-1
    ).astype(np.float32)


# --------------------------------------------------------------------------- offline tracks
# The expert datasets log, per 10 Hz step, the M nearest vehicles sorted nearest first
# (``neighbours [T,M,7]``: present, x, y, vx, vy, heading, length, world frame) with no
# vehicle ids, so a row is not one vehicle over time. :func:`associate` links detections of
# consecutive steps into tracks; :func:`episode_tracks` adds the ego's own track from its
# pose; :func:`cut_scenes` samples the tracks every ``TRACK_STEPS`` steps and cuts the scenes
# a trajectory predictor trains on (node 0 the target, :class:`SceneSpec`).

#: association gate (m): a detection continues a track only if it lies within this distance
#: of the track's constant-velocity prediction (last position + logged velocity * dt). At
#: 10 Hz a vehicle braking at 8 m/s^2 departs from that prediction by 4 cm, while two
#: vehicles in one lane are >= 5 m (a car length) apart and adjacent lanes 4 m apart, so
#: 1.5 m separates "same vehicle" from "another vehicle" with a wide margin either way.
ASSOCIATION_GATE = 1.5
#: the columns of a world track: :data:`~drivelab.schema.TRACK_FEATURES` + heading (rad)
WORLD_TRACK_FIELDS = ("x", "y", "vx", "vy", "heading")
#: regions of interest (lateral, longitudinal half-widths, m, in the target's frame), STF-SAC
#: Table 1: highway "horizontal +-4 m, vertical +-70 m"; intersection "+-15 m x +-10 m"
ROI = {"highway": (4.0, 70.0), "intersection": (15.0, 10.0)}


def associate(
    neighbours: np.ndarray, dt: float | None = None, gate: float = ASSOCIATION_GATE
) -> np.ndarray:
    """Track ids ``int64 [T,M]`` (-1 where a row is absent) for a neighbour log
    ``[T,M,>=5]`` (present, x, y, vx, vy, ...; rows in any order at each step).

    Global nearest neighbour, greedy: at each step every track alive at the previous step
    predicts its position at constant velocity (``x + v dt``, its logged velocity); the
    (track, detection) pairs closer than ``gate`` metres are taken shortest first, each
    track and detection at most once (with vehicles metres apart and a gate of 1.5 m this
    equals the optimal assignment); every detection left over starts a new track. A track
    not matched at a step ends there: a vehicle that leaves the M nearest and comes back
    gets a new id (the scenes treat it as a new vehicle).
    """
    nb = np.asarray(neighbours, dtype=np.float64)
    if nb.ndim != 3 or nb.shape[-1] < 5:
        raise ValueError(
            f"neighbours must be [T, M, >=5] (present, x, y, vx, vy, ...), got {nb.shape}"
        )
    if not gate > 0:
        raise ValueError(f"gate={gate} must be > 0 m")
    step = CONTROL_DT if dt is None else float(dt)
    ids = np.full(nb.shape[:2], -1, dtype=np.int64)
    next_id = 0
    prev_rows = np.zeros(0, dtype=np.int64)
    for t in range(nb.shape[0]):
        rows = np.flatnonzero(nb[t, :, 0] > 0.5)
        taken: dict[int, int] = {}
        if len(prev_rows) and len(rows):
            pred = nb[t - 1, prev_rows, 1:3] + step * nb[t - 1, prev_rows, 3:5]
            dist = np.linalg.norm(pred[:, None, :] - nb[t, rows, 1:3][None], axis=-1)
            used_prev, used_now = set(), set()
            for flat in np.argsort(dist, axis=None, kind="stable"):
                i, j = divmod(int(flat), len(rows))
                if dist[i, j] >= gate:
                    break
                if i in used_prev or j in used_now:
                    continue
                used_prev.add(i)
                used_now.add(j)
                taken[j] = int(ids[t - 1, prev_rows[i]])
        for j, row in enumerate(rows):
            if j in taken:
                ids[t, row] = taken[j]
            else:
                ids[t, row] = next_id
                next_id += 1
        prev_rows = rows
    return ids


def episode_tracks(
    pose: np.ndarray,
    ego: np.ndarray,
    neighbours: np.ndarray,
    gate: float = ASSOCIATION_GATE,
) -> tuple[np.ndarray, np.ndarray]:
    """World tracks ``float32 [N,T,5]`` (:data:`WORLD_TRACK_FIELDS`) and their validity
    ``bool [N,T]`` of one episode: track 0 is the ego (``pose`` x, y, heading; velocity =
    ``ego`` speed along the heading, as highway-env's ``vehicle.velocity``), tracks 1.. the
    neighbours as :func:`associate` links them (each valid on one contiguous run of steps)."""
    pose = np.asarray(pose, dtype=np.float64)
    speed = np.asarray(ego, dtype=np.float64)[:, 0]
    nb = np.asarray(neighbours, dtype=np.float64)
    n_steps = pose.shape[0]
    if nb.shape[0] != n_steps or speed.shape[0] != n_steps:
        raise ValueError(
            f"pose {pose.shape}, ego {np.shape(ego)} and neighbours {nb.shape} need the same T"
        )
    ids = associate(nb, gate=gate)
    n_tracks = 1 + (int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0)
    tracks = np.zeros((n_tracks, n_steps, len(WORLD_TRACK_FIELDS)), dtype=np.float32)
    valid = np.zeros((n_tracks, n_steps), dtype=bool)
    h = pose[:, 2]
    tracks[0] = np.stack([pose[:, 0], pose[:, 1], speed * np.cos(h), speed * np.sin(h), h], axis=-1)
    valid[0] = True
    t_idx, rows = np.nonzero(ids >= 0)
    k = ids[t_idx, rows] + 1
    tracks[k, t_idx] = nb[t_idx, rows][:, [1, 2, 3, 4, 5]]
    valid[k, t_idx] = True
    return tracks, valid


@dataclass(frozen=True)
class SceneSpec:
    """How :func:`cut_scenes` cuts scenes from an episode's tracks.

    ``steps``: control steps between samples (TRACK_STEPS); ``t_in`` / ``t_out``: input and
    output samples; ``max_nodes``: V, the target plus at most V - 1 others; ``roi``: lateral
    and longitudinal half-widths (m) of the region of interest in the target's frame (the
    order of :data:`ROI` and of the RL state's ``roi``); ``anchor_every``: control steps
    between consecutive scenes' last input samples; ``targets``: ``all`` (the ego and every
    neighbour with ``t_in + t_out`` complete samples) or ``ego`` (the ego alone).
    """

    steps: int = 2
    t_in: int = 10
    t_out: int = 10
    max_nodes: int = 9
    roi: tuple[float, float] = ROI["highway"]
    anchor_every: int = 2
    targets: str = "all"

    def __post_init__(self) -> None:
        problems = [
            f"{k}={getattr(self, k)} must be >= 1"
            for k in ("steps", "t_in", "t_out", "max_nodes", "anchor_every")
            if int(getattr(self, k)) < 1
        ]
        if self.targets not in ("all", "ego"):
            problems.append(f"targets={self.targets!r} must be 'all' or 'ego'")
        if len(self.roi) != 2 or min(self.roi) <= 0:
            problems.append(
                f"roi={self.roi} must be two positive half-widths (lateral, longitudinal)"
            )
        if problems:
            raise ValueError("SceneSpec: " + "; ".join(problems))

    @property
    def span(self) -> int:
        """Control steps from the first input sample to the last output sample."""
        return (self.t_in + self.t_out - 1) * self.steps


#: the arrays of a scene set (:func:`cut_scenes`), S scenes: name -> (shape, dtype)
SCENE_FIELDS = {
    "tracks": (
        "[S,V,T_in,4] x, y, vx, vy in the target's frame at the last input sample",
        "float32",
    ),
    "mask": ("[S,V] True where the node is a vehicle (node 0: the target)", "bool"),
    "future": ("[S,V,T_out,4] the next T_out samples, same frame (zeros where unknown)", "float32"),
    "future_mask": ("[S,V,T_out] True where the future sample is logged (node 0: all)", "bool"),
    "target": ("[S] track index of the target (0: the ego)", "int32"),
    "anchor": ("[S] control step of the last input sample", "int32"),
}


def _empty_scenes(spec: SceneSpec) -> dict[str, np.ndarray]:
    v, ti, to = spec.max_nodes, spec.t_in, spec.t_out
    return {
        "tracks": np.zeros((0, v, ti, 4), np.float32),
        "mask": np.zeros((0, v), bool),
        "future": np.zeros((0, v, to, 4), np.float32),
        "future_mask": np.zeros((0, v, to), bool),
        "target": np.zeros(0, np.int32),
        "anchor": np.zeros(0, np.int32),
    }


def _back_extrapolated(samples: np.ndarray, ok: np.ndarray, dt: float) -> np.ndarray:
    """``[T_in,4]`` world samples whose leading missing ones (``ok`` False: the vehicle was
    not yet tracked) are filled backwards at the earliest sample's velocity, as the RL
    state does online (:class:`drivelab.rl.observation.StateBuilder`)."""
    first = int(np.argmax(ok))
    if first == 0:
        return samples
    out = samples.copy()
    k = np.arange(first, 0, -1, dtype=np.float64)[:, None]
    out[:first, :2] = samples[first, :2] - samples[first, 2:4] * dt * k
    out[:first, 2:4] = samples[first, 2:4]
    return out


def cut_scenes(tracks: np.ndarray, valid: np.ndarray, spec: SceneSpec) -> dict[str, np.ndarray]:
    """The scenes (:data:`SCENE_FIELDS`) of one episode's world tracks (:func:`episode_tracks`).

    One scene per (anchor, target): anchors every ``spec.anchor_every`` steps, the last input
    sample at the anchor, samples every ``spec.steps`` steps; a target has all ``t_in +
    t_out`` samples. Its other nodes are the vehicles tracked at the anchor inside the
    target's region of interest (``|y| <= roi[0]``, ``|x| <= roi[1]``, target frame), nearest
    first, at most ``max_nodes - 1``; a node tracked for less than ``t_in`` samples has its
    history back-extrapolated at constant velocity (so every node the predictor sees has a
    complete input, as online), and its future is masked where the log lost it. Everything
    is in the target's frame at the anchor (:func:`to_target_frame`, heading = the target's
    logged heading). Nodes past the real ones are zeros with ``mask`` False.
    """
    tr = np.asarray(tracks, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    n_steps = tr.shape[1]
    out = {k: [] for k in SCENE_FIELDS}
    first_anchor = (spec.t_in - 1) * spec.steps
    last_anchor = n_steps - 1 - spec.t_out * spec.steps
    dt = spec.steps * CONTROL_DT
    lat, lon = spec.roi
    for a in range(first_anchor, last_anchor + 1, spec.anchor_every):
        t_hist = a - spec.steps * np.arange(spec.t_in - 1, -1, -1)
        t_fut = a + spec.steps * np.arange(1, spec.t_out + 1)
        hist_ok, fut_ok = ok[:, t_hist], ok[:, t_fut]
        present = np.flatnonzero(ok[:, a])
        targets = [k for k in present if hist_ok[k].all() and fut_ok[k].all()]
        if spec.targets == "ego":
            targets = [k for k in targets if k == 0]
        for k in targets:
            origin, heading = tr[k, a, :2], float(tr[k, a, 4])
            others = present[present != k]
            rel = to_target_frame(tr[others, a, :4], origin, heading)
            inside = (np.abs(rel[:, 1]) <= lat) & (np.abs(rel[:, 0]) <= lon)
            others, rel = others[inside], rel[inside]
            order = np.argsort(np.hypot(rel[:, 0], rel[:, 1]), kind="stable")
            nodes = [k, *others[order][: spec.max_nodes - 1].tolist()]
            scene_tracks = np.zeros((spec.max_nodes, spec.t_in, 4), np.float32)
            future = np.zeros((spec.max_nodes, spec.t_out, 4), np.float32)
            future_mask = np.zeros((spec.max_nodes, spec.t_out), bool)
            mask = np.zeros(spec.max_nodes, bool)
            for row, node in enumerate(nodes):
                hist = _back_extrapolated(tr[node, t_hist, :4], hist_ok[node], dt)
                scene_tracks[row] = to_target_frame(hist, origin, heading)
                # the future as far as the log follows the vehicle (a contiguous run)
                known = np.cumprod(fut_ok[node]).astype(bool)
                future[row, known] = to_target_frame(tr[node, t_fut[known], :4], origin, heading)
                future_mask[row] = known
                mask[row] = True
            for name, value in (
                ("tracks", scene_tracks),
                ("mask", mask),
                ("future", future),
                ("future_mask", future_mask),
                ("target", k),
                ("anchor", a),
            ):
                out[name].append(value)
    if not out["target"]:
        return _empty_scenes(spec)
    return {name: np.asarray(values, dtype=SCENE_FIELDS[name][1]) for name, values in out.items()}
