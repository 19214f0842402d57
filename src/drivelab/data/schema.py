"""The training window every data source yields (K1 = history frames, H = horizon).

Images are float32 in [0, 1]; waypoints are in the ego frame (x forward, y left, metres),
sampled at 2 Hz as in TEX-Drive Sec. 4.1. ``history_*`` is ordered oldest first; the last
history frame is the one ``stride`` steps before the current frame.
"""

from __future__ import annotations

#: field -> (shape description, dtype)
WINDOW_FIELDS: dict[str, tuple[str, str]] = {
    "image": ("[C,H,W]", "float32"),
    "ego": ("[E] speed, heading, steering, acceleration, lateral offset", "float32"),
    "goal": ("[G] route command one-hot (left, straight, right) + goal (x, y) in ego frame",
             "float32"),
    "history_image": ("[K1,C,H,W]", "float32"),
    "history_ego": ("[K1,E]", "float32"),
    "history_mask": ("[K1] True where the frame is real, False where padded", "bool"),
    "waypoints": ("[H,2] future ego positions in the current ego frame", "float32"),
}

EGO_FIELDS = ("speed", "heading", "steering", "acceleration", "lateral_offset")
COMMANDS = ("left", "straight", "right")
EGO_DIM = len(EGO_FIELDS)
GOAL_DIM = len(COMMANDS) + 2
