"""Open-loop trust-region score in the spirit of WOD-E2E's Rater Feedback Score (RFS).

Each frame has R rater reference trajectories with quality scores in [0, 10]
(:mod:`drivelab.commands.raters`). A prediction inside both trust regions of a reference -- at the
middle (waypoint ``H//2 - 1``, 1.0 s) and at the end (waypoint ``H - 1``, 2.0 s) of the
horizon -- receives that reference's quality; outside, the quality decays exponentially
with the normalised distance, down to a floor. The frame score is the best over its
references. Details, thresholds and the quality rule: ``docs/openloop-score.md``.

Errors are split along each reference's direction of travel at that waypoint (the heading
from the previous reference waypoint, or from the ego origin for the first one; a standing
reference keeps the last direction, the ego's x axis at first): longitudinal along it,
lateral across it. Thresholds scale with the ego speed at the frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: lateral half-width (m) of the trust region at the middle and at the end of the horizon
LATERAL = (0.5, 1.0)
#: longitudinal half-length (m) of the trust region at the middle and at the end
LONGITUDINAL = (2.0, 4.0)
#: speed scaling: factor ``SCALE_LOW`` at <= ``SPEED_LOW`` m/s, linear up to ``SCALE_HIGH``
#: at >= ``SPEED_HIGH`` m/s (WOD-E2E's RFS widens its trust regions with speed)
SPEED_LOW, SPEED_HIGH = 1.4, 11.0
SCALE_LOW, SCALE_HIGH = 0.5, 1.0
#: score multiplier per threshold width beyond the trust region
DECAY = 0.1
#: the lowest score a frame with a reference receives
FLOOR = 4.0
#: a reference step shorter than this (m) keeps the previous direction of travel
MIN_STEP = 0.1


def speed_factor(
    speed: np.ndarray,
    speed_low: float = SPEED_LOW,
    speed_high: float = SPEED_HIGH,
    scale_low: float = SCALE_LOW,
    scale_high: float = SCALE_HIGH,
) -> np.ndarray:
    """Trust-region scale per frame: linear in speed between the two anchors, clamped."""
    return np.interp(
        np.asarray(speed, dtype=np.float64), [speed_low, speed_high], [scale_low, scale_high]
    )


def eval_steps(horizon: int) -> tuple[int, int]:
    """Waypoint indices of the middle and the end of the horizon (H=4: 1.0 s and 2.0 s)."""
    return max(horizon // 2 - 1, 0), horizon - 1


def travel_directions(refs: np.ndarray) -> np.ndarray:
    """Unit direction of travel ``[..., H, 2]`` of trajectories ``[..., H, 2]`` at each
    waypoint: from the previous waypoint (the origin before the first); a step shorter than
    :data:`MIN_STEP` keeps the previous direction (ego x axis at first)."""
    refs = np.asarray(refs, dtype=np.float64)
    prev = np.concatenate([np.zeros_like(refs[..., :1, :]), refs[..., :-1, :]], axis=-2)
    step = refs - prev
    norm = np.linalg.norm(step, axis=-1, keepdims=True)
    out = np.empty_like(refs)
    last = np.zeros(refs.shape[:-2] + (2,))
    last[..., 0] = 1.0
    for k in range(refs.shape[-2]):
        ok = norm[..., k, :] >= MIN_STEP
        last = np.where(ok, step[..., k, :] / np.maximum(norm[..., k, :], MIN_STEP), last)
        out[..., k, :] = last
    return out


def trust_region_scores(
    pred: np.ndarray,
    refs: np.ndarray,
    quality: np.ndarray,
    ref_mask: np.ndarray,
    speed: np.ndarray,
    lateral: Sequence[float] = LATERAL,
    longitudinal: Sequence[float] = LONGITUDINAL,
    speed_low: float = SPEED_LOW,
    speed_high: float = SPEED_HIGH,
    scale_low: float = SCALE_LOW,
    scale_high: float = SCALE_HIGH,
    decay: float = DECAY,
    floor: float = FLOOR,
) -> dict[str, np.ndarray]:
    """Trust-region score of ``pred [B,H,2]`` against ``refs [B,R,H,2]`` (ego frame).

    ``quality [B,R]`` in [0, 10], ``ref_mask [B,R]`` (False: no reference in that slot),
    ``speed [B]`` m/s. Normalised distance to reference r: ``d_r`` = max over the two
    evaluation times and the two axes of |error| / threshold. ``score_r = quality_r`` if
    ``d_r <= 1``, else ``max(floor, quality_r * decay ** (d_r - 1))``; the frame takes the
    best reference. Returns ``score [B]`` (NaN without a valid reference), ``ref [B]`` (the
    reference used, -1 without), ``inside [B]`` (inside that reference's trust regions),
    ``distance [B]`` (its d_r), ``valid [B]`` and ``distances [B,R]`` (inf where masked).
    """
    pred = np.asarray(pred, dtype=np.float64)
    refs = np.asarray(refs, dtype=np.float64)
    quality = np.asarray(quality, dtype=np.float64)
    ref_mask = np.asarray(ref_mask, dtype=bool)
    speed = np.asarray(speed, dtype=np.float64).reshape(-1)
    b, r, h = refs.shape[:3]
    if (
        pred.shape != (b, h, 2)
        or quality.shape != (b, r)
        or ref_mask.shape != (b, r)
        or speed.shape != (b,)
    ):
        raise ValueError(
            f"trust_region_scores: pred {pred.shape}, refs {refs.shape}, quality "
            f"{quality.shape}, ref_mask {ref_mask.shape}, speed {speed.shape}; "
            f"expected [B,H,2], [B,R,H,2], [B,R], [B,R], [B]"
        )
    steps = list(eval_steps(h))
    direction = travel_directions(refs)[:, :, steps]  # [B,R,2,2]
    normal = np.stack([-direction[..., 1], direction[..., 0]], axis=-1)  # left of travel
    error = pred[:, None, steps] - refs[:, :, steps]  # [B,R,2,2]
    lon = np.abs(np.sum(error * direction, axis=-1))  # [B,R,2]
    lat = np.abs(np.sum(error * normal, axis=-1))
    scale = speed_factor(speed, speed_low, speed_high, scale_low, scale_high)[:, None, None]
    lon_thr = np.asarray(longitudinal, dtype=np.float64)[None, None, :] * scale
    lat_thr = np.asarray(lateral, dtype=np.float64)[None, None, :] * scale
    dist = np.maximum(lon / lon_thr, lat / lat_thr).max(axis=-1)  # [B,R]
    dist = np.where(ref_mask, dist, np.inf)
    outside = np.maximum(floor, quality * np.power(float(decay), np.maximum(dist - 1.0, 0.0)))
    per_ref = np.where(dist <= 1.0, quality, outside)
    per_ref = np.where(ref_mask, per_ref, -np.inf)
    valid = ref_mask.any(axis=1)
    best = np.argmax(per_ref, axis=1) if r else np.zeros(b, dtype=np.int64)
    rows = np.arange(b)
    score = np.where(valid, per_ref[rows, best] if r else np.nan, np.nan)
    distance = np.where(valid, dist[rows, best] if r else np.inf, np.inf)
    return {
        "score": score,
        "ref": np.where(valid, best, -1),
        "inside": valid & (distance <= 1.0),
        "distance": distance,
        "valid": valid,
        "distances": dist,
    }


def summarise(
    result: Mapping[str, np.ndarray], groups: Sequence[str] | None = None
) -> dict[str, Any]:
    """``overall`` and ``per_scenario`` (with ``groups``, one name per frame): mean, std,
    count of scored frames, fraction inside, and frames without a reference (excluded)."""

    def stats(idx: np.ndarray) -> dict[str, Any]:
        valid = result["valid"][idx]
        s = result["score"][idx][valid]
        return {
            "score": float(s.mean()) if len(s) else None,
            "std": float(s.std()) if len(s) else None,
            "count": int(len(s)),
            "inside": float(result["inside"][idx][valid].mean()) if len(s) else None,
            "no_reference": int((~valid).sum()),
        }

    everything = np.arange(len(result["score"]))
    out: dict[str, Any] = {"overall": stats(everything)}
    if groups is not None:
        names = np.asarray(groups)
        out["per_scenario"] = {g: stats(np.flatnonzero(names == g)) for g in sorted(set(groups))}
    return out


def thresholds(settings: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The keyword arguments of :func:`trust_region_scores` from YAML ``settings`` (the
    ``openloop.trust_region`` node; missing keys take the module constants)."""
    s = dict(settings or {})
    scale = dict(s.get("speed_scale") or {})
    return {
        "lateral": [float(x) for x in s.get("lateral", LATERAL)],
        "longitudinal": [float(x) for x in s.get("longitudinal", LONGITUDINAL)],
        "speed_low": float(scale.get("speed_low", SPEED_LOW)),
        "speed_high": float(scale.get("speed_high", SPEED_HIGH)),
        "scale_low": float(scale.get("scale_low", SCALE_LOW)),
        "scale_high": float(scale.get("scale_high", SCALE_HIGH)),
        "decay": float(s.get("decay", DECAY)),
        "floor": float(s.get("floor", FLOOR)),
    }
