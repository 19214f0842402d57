"""The training window every data source yields (K1 = history frames, H = horizon), and the
chunk batches of consecutive frames (the sequence interface, below WINDOW_FIELDS).

Images are float32 in [0, 1]; waypoints are in the ego frame (x forward, y left, metres),
sampled at 2 Hz as in TEX-Drive Sec. 4.1. ``history_*`` is ordered oldest first; the last
history frame is the one ``stride`` steps before the current frame.
"""

from __future__ import annotations

import functools

import numpy as np

from drivelab.errors import DataError

#: field -> (shape description, dtype)
WINDOW_FIELDS: dict[str, tuple[str, str]] = {
    "image": ("[C,H,W]", "float32"),
    "ego": ("[E] speed, heading, steering, acceleration, lateral offset", "float32"),
    "goal": (
        "[G] route command one-hot (left, straight, right) + goal (x, y) in ego frame",
        "float32",
    ),
    "history_image": ("[K1,C,H,W]", "float32"),
    "history_ego": ("[K1,E]", "float32"),
    "history_mask": ("[K1] True where the frame is real, False where padded", "bool"),
    "waypoints": ("[H,2] future ego positions in the current ego frame", "float32"),
    "ego_past": (
        "[P,3] the ego's past states at steps t - 5k, k = P..1 (2 Hz, oldest first): "
        "(x, y) in the current ego frame / PAST_SCALE and speed / EGO_SCALE[0]; zeros before "
        "the episode start",
        "float32",
    ),
    "ego_past_mask": ("[P] True where the past state is real (after the episode start)", "bool"),
}

#: The sequence interface (``data.batching=chunks``, :mod:`drivelab.data.chunks`): a batch is C
#: contiguous pieces ("chunks") of episodes, frame j of chunk c at step ``first + j*step`` of
#: its episode (``data.chunks.step``: the history stride by default, so every history frame
#: of a window is a frame of its chunk; 1 for consecutive 10 Hz steps, e.g. world models),
#: padded to the longest chunk L. Every frame is encoded once, however many windows read it.
#: ``batch["chunk"]``: field -> (shape, dtype).
CHUNK_FIELDS: dict[str, tuple[str, str]] = {
    "image": (
        "[C,L,C_img,H,W] frames as stored (0-255; divide by 255 for WINDOW_FIELDS' "
        "scale, as drivelab.model does), zeros where padded",
        "uint8",
    ),
    "ego": ("[C,L,E] the model's ego vector per frame (as WINDOW_FIELDS' ego)", "float32"),
    "goal": ("[C,L,G] the model's goal vector per frame", "float32"),
    "action": (
        "[C,L,2] expert action at the frame's step (step=1: the actions between "
        "consecutive frames)",
        "float32",
    ),
    "action_interval": (
        "[C,L,2] mean expert action from the frame's step to the next frame's (a world "
        "model's a_t between consecutive chunk frames; = action at step=1)",
        "float32",
    ),
    "pose": ("[C,L,3] ego world x, y, heading", "float32"),
    "perturbed": ("[C,L] collection noise on the executed action at that step", "bool"),
    "step": ("[C,L] step t of the frame in its episode, -1 where padded", "int64"),
    "mask": ("[C,L] True where the frame is real, False where padded", "bool"),
    "first": ("[C,L] True at step 0 of an episode (recurrent state resets here)", "bool"),
    "episode": ("[C] episode number in the split", "int64"),
    "bev": ("[C,L,6,Hb,Wb] BEV as stored (0-255), only with data.source.bev", "uint8"),
    "neighbours": (
        "[C,L,M,7] raw neighbour log (STEP_FIELDS), only with data.source.neighbours",
        "float32",
    ),
}
#: The windows of a chunk batch (W of them, top-level keys, what losses read): a window's
#: current frame and its K1 history frames are frames of its chunk, found by flat index
#: ``c * L + j`` into the chunk fields; history padding (before the episode start) exactly as
#: WINDOW_FIELDS, with zero features instead of encoded zero images.
CHUNK_WINDOW_FIELDS: dict[str, tuple[str, str]] = {
    "window_index": ("[W] flat frame index of the window's current frame", "int64"),
    "history_index": (
        "[W,K1] flat frame indices of its history (oldest first), 0 where padded",
        "int64",
    ),
    "history_mask": ("[W,K1] True where the history frame is real", "bool"),
    "ego": ("[W,E]", "float32"),
    "goal": ("[W,G]", "float32"),
    "waypoints": ("[W,H,2]", "float32"),
    "waypoint_mask": ("[W,H]", "bool"),
    "action": ("[W,2]", "float32"),
    "ego_past": ("[W,P,3] (WINDOW_FIELDS)", "float32"),
    "ego_past_mask": ("[W,P]", "bool"),
}

SIM_HZ = 10  # simulation and control steps per second
CONTROL_DT = 1.0 / SIM_HZ  # s per control step
WAYPOINT_DT = 0.5  # s between future waypoints (2 Hz, TEX-Drive Sec. 4.1)
WAYPOINT_STEPS = round(WAYPOINT_DT * SIM_HZ)  # control steps between waypoints
#: past states every window carries (``ego_past``): P = 4 at the waypoints' 2 Hz, 2 s back
#: (Open X-AV Table 5 row 5, "past speeds and past positions as status tokens"; the paper
#: gives no count); positions divided by PAST_SCALE (m), as the goal's GOAL_SCALE
PAST_STATES = 4
PAST_SCALE = 30.0
#: the window fields holding them (what a planner with past states lists in Planner.reads)
PAST_FIELDS = ("ego_past", "ego_past_mask")

#: Neighbour tracks for trajectory prediction (STF-SAC Sec. 3.1.1: 10 input and 10 output
#: steps of (x, y, vx, vy) relative to the target vehicle): one sample every TRACK_STEPS
#: control steps (0.2 s, so 2 s of history and 2 s of forecast; the paper is silent on the
#: rate, NGSIM's US101/Lankershim are logged at 10 Hz and commonly downsampled to 5 Hz)
TRACK_FEATURES = ("x", "y", "vx", "vy")
TRACK_STEPS = 2
TRACK_IN = 10
TRACK_OUT = 10
#: divide neighbour positions (m) and velocities (m/s) by these in the RL state
NEIGHBOUR_SCALE = (50.0, 10.0, 20.0, 20.0)

EGO_FIELDS = ("speed", "heading", "steering", "acceleration", "lateral_offset")
COMMANDS = ("left", "straight", "right")
EGO_DIM = len(EGO_FIELDS)
GOAL_DIM = len(COMMANDS) + 2

#: What an expert episode stores per control step (10 Hz) on disk, T steps per episode.
#: Raw physical units; the window source normalises ego by EGO_SCALE. field -> (shape, dtype)
STEP_FIELDS: dict[str, tuple[str, str]] = {
    "image": (
        "[T,3,H,W] rendered top-down RGB (the model's image with data.spec.sensor=topdown)",
        "uint8",
    ),
    "ego": (
        "[T,5] speed m/s, heading rad, steering rad, acceleration m/s^2, lateral offset m",
        "float32",
    ),
    "command": ("[T] index into COMMANDS (next manoeuvre on the route)", "int8"),
    "goal_xy": ("[T,2] goal position in the ego frame (x forward, y left), m", "float32"),
    "bev": (
        "[T,6,Hb,Wb] drivable, lane lines, vehicles, ego, route, signal (255 red, 128 green)",
        "uint8",
    ),
    "action": ("[T,2] expert's ContinuousAction [acc, steer] in [-1, 1]", "float32"),
    "pose": ("[T,3] ego world x, y, heading (highway-env frame)", "float32"),
    "neighbours": (
        "[T,M,7] present, x, y, vx, vy, heading, length of the M nearest vehicles, world frame",
        "float32",
    ),
    "perturbed": (
        "[T] True where collection noise was added to the executed action (the "
        "stored action is the expert's own; drivelab.collect `collect.noise`)",
        "bool",
    ),
}
#: Per-step fields a dataset stores only when collected with them (``collect.sensors``); a
#: shard without them is complete. field -> (shape, dtype), as STEP_FIELDS.
OPTIONAL_STEP_FIELDS: dict[str, tuple[str, str]] = {
    "front": (
        "[T,3,Hf,Wf] forward-facing pinhole camera RGB (drivelab.sim.camera.FrontCamera; "
        "collect.sensors includes front, its settings in the manifest's collection.front)",
        "uint8",
    ),
    # DAgger rounds (drivelab.commands.dagger): the student drove, so the waypoint labels are
    # not the episode's own future but the privileged expert's, from shadow rollouts of a
    # copy of the simulator at every plan step (drivelab.sim.relabel)
    "label_waypoints": (
        "[T,H,2] the expert's waypoints from this step's state, ego frame of the step "
        "(zeros where not labelled)",
        "float32",
    ),
    "label_mask": ("[T,H] True where label_waypoints[t, k] is real", "bool"),
    "labelled": ("[T] True at the steps the expert labelled (every plan step)", "bool"),
    "expert_driven": ("[T] True where the executed action was the expert's (β)", "bool"),
}
#: what a shard's ``outcome`` keeps of a scenario's ``info["drivelab"]`` at the episode's end
#: (collection and DAgger rollouts alike)
OUTCOME_KEYS = (
    "success",
    "crashed",
    "hit_static",
    "timed_out",
    "route_completion",
    "red_light",
    "speeding_steps",
    "off_road_steps",
)
#: the stored-label fields of a DAgger shard (OPTIONAL_STEP_FIELDS): present together
LABEL_FIELDS = ("label_waypoints", "label_mask", "labelled", "expert_driven")
#: the sensors a dataset can record (``collect.sensors``) and the model can see
#: (``data.spec.sensor``) -> the step field holding its frames
SENSORS: dict[str, str] = {"topdown": "image", "front": "front"}
#: what every collection records (the default ``collect.sensors``)
DEFAULT_SENSORS = ("topdown",)
BEV_CHANNELS = ("drivable", "lane_lines", "vehicles", "ego", "route", "signal")
#: divide raw ego measurements by these to get the model's ego vector (order of EGO_FIELDS)
EGO_SCALE = (20.0, 1.0, 1.0, 5.0, 1.0)
#: goal_xy is divided by this in the model's goal vector (command one-hot + goal_xy / scale)
GOAL_SCALE = 30.0


def ego_weights(ego_inputs=EGO_FIELDS):
    """``float32 [5]``: 1 / EGO_SCALE for the fields in ``ego_inputs``, 0 for the others
    (read-only, cached per field set: the closed-loop agent asks at every plan step).

    Zeroing a field (``data.spec.ego_inputs``) keeps the ego width but hides that measurement
    from the model: lateral offset, lane-relative heading and steering tell a behaviour-cloned
    model "a lane change is under way", and in closed loop it then continues its own drift
    (the copycat / inertia problem, Wen et al. 2020, Codevilla et al. 2019).
    """
    return _ego_weights(tuple(ego_inputs))


@functools.lru_cache(maxsize=64)
def _ego_weights(ego_inputs: tuple[str, ...]) -> np.ndarray:
    unknown = [f for f in ego_inputs if f not in EGO_FIELDS]
    if unknown:
        raise DataError(
            f"data.spec.ego_inputs names unknown fields {unknown}; choose from {list(EGO_FIELDS)}."
        )
    keep = np.array([f in ego_inputs for f in EGO_FIELDS], dtype=np.float32)
    weights = keep / np.asarray(EGO_SCALE, dtype=np.float32)
    weights.setflags(write=False)
    return weights


def ego_goal_vectors(ego, command, goal_xy, ego_inputs=EGO_FIELDS):
    """Raw ego ``[..., 5]``, command index ``[...]``, goal_xy ``[..., 2]`` -> the model's ego
    ``[..., 5]`` and goal ``[..., G]`` vectors (one step, or a batch of steps at once).

    ego / EGO_SCALE (fields outside ``ego_inputs`` zeroed, :func:`ego_weights`); goal =
    one-hot(command) over COMMANDS + goal_xy / GOAL_SCALE. The one normalisation shared by
    the training windows and the closed-loop agent.
    """
    ego_v = np.asarray(ego, dtype=np.float32) * ego_weights(ego_inputs)
    if np.ndim(command) == 0:
        goal = np.zeros(GOAL_DIM, dtype=np.float32)
        goal[int(command)] = 1.0
    else:  # a batch: the same one-hot per row
        index = np.asarray(command, dtype=np.intp)
        goal = np.zeros((*index.shape, GOAL_DIM), dtype=np.float32)
        if index.ndim == 1:
            goal[np.arange(len(index)), index] = 1.0
        else:
            np.put_along_axis(goal, index[..., None], np.float32(1.0), axis=-1)
    goal[..., len(COMMANDS) :] = np.asarray(goal_xy, dtype=np.float32) / np.float32(GOAL_SCALE)
    return ego_v, goal
