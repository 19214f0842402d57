"""Closed-loop and open-loop driving metrics (TEX-Drive Sec. 4.1: Bench2Drive's protocol).

Closed loop: each evaluated episode is summarised by the evaluator as a dict with
:data:`SUMMARY_KEYS` (facts from the scenario's :class:`drivelab.sim.base.ScenarioStatus`
plus bookkeeping); :func:`episode_driving_score` scores one, :func:`aggregate` reduces many
into overall / per-scenario / per-ability tables.

Driving Score (Bench2Drive / CARLA leaderboard): ``DS = 100 * RC * prod_i p_i`` with RC the
route completion in [0, 1] and one multiplicative penalty per infraction. The CARLA
leaderboard factors (the leaderboard's ``statistics_manager.py``) are used where
CARLA has the infraction, and :data:`DEFAULT_PENALTIES` documents the two drivelab adds:

=============  =====  =================================================================
key            value  applied
=============  =====  =================================================================
vehicle        0.6    per vehicle collision (``crashed``; or a ``vehicle_collisions`` count)
static         0.65   per static/layout collision (``hit_static``; or ``static_collisions``)
red_light      0.7    per red light run (``red_light`` is a count)
timeout        0.7    once, if the time limit ran out before success (``timed_out``)
off_road       1.0    a *weight* w: factor ``1 - w * off_road_steps / steps``. CARLA does not
                      multiply for leaving the route; it removes the off-route percentage of
                      the route from RC. Scaling DS by the fraction of the episode spent off
                      the road is the same idea on highway-env, whose routes have no lanes of
                      their own to be "off".
speeding      0.8    per started ``speeding_event_s`` (default 5 s) spent above the limit:
                      a 1 s overshoot costs 0.8 like a stop sign in CARLA (0.8), a whole
                      30 s episode at speed costs 0.8^6 = 0.26, i.e. worse than one red light.
=============  =====  =================================================================

Rates follow the STF-SAC paper's tables, whose success + crash + overtime rates sum to 100 %:
an episode is a *success*, else a *crash* (any collision), else *overtime* (timed out, or
blocked: ``blocked`` or ``blocked_steps`` >= 10 s, without success), else *other* (e.g. it
ended off the road). ``multi_ability`` is Bench2Drive's multi-ability score: the mean over
the five abilities (:data:`drivelab.sim.base.ABILITIES`) of their success rates.

Open loop: :func:`open_loop_metrics` compares predicted and logged waypoints (L2 per horizon
step as Bench2Drive's "L2 Error", ADE, FDE) and checks the predicted trajectory for
collisions with the logged neighbours at the same future times. "Avg." is TEX-Drive's
(Table 1 "Avg. L2", Table 5 "Avg." of L2 and Collision): the plain mean of the per-horizon
values, e.g. ST-P3's (1.33 + 2.11 + 2.90) / 3 = 2.11 in Table 5. The collision test
(:func:`boxes_overlap`) places the ego's ``ego_length x ego_width`` box (highway-env's 5 m x
2 m) at every predicted waypoint, heading along the predicted motion, and each logged
neighbour's box (its logged length and heading; width 2 m, the log has none) at the same
time; two oriented rectangles collide when no separating axis exists (touching counts).
:mod:`drivelab.commands.openloop` runs these over the validation split.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from drivelab.errors import PluginError
from drivelab.eval.metric import (
    BLOCKED_S,
    SPEEDING_EVENT_S,
    Metric,
    Scoring,
    episode_numbers,
    installed,
)
from drivelab.sim.base import ABILITIES, SIM_HZ

#: keys every episode summary must have (the evaluator's contract)
SUMMARY_KEYS = (
    "scenario",
    "ability",
    "route_completion",
    "success",
    "crashed",
    "hit_static",
    "off_road_steps",
    "red_light",
    "speeding_steps",
    "timed_out",
    "steps",
    "reward",
    "wall_time",
)
#: optional summary keys: counts (override the booleans), blocking, distance for per-km rates
OPTIONAL_KEYS = (
    "vehicle_collisions",
    "static_collisions",
    "blocked",
    "blocked_steps",
    "distance",
    "route_length",
)
#: CARLA leaderboard factors + drivelab's off-road weight and speeding factor (module docs)
DEFAULT_PENALTIES: dict[str, float] = {
    "vehicle": 0.6,
    "static": 0.65,
    "red_light": 0.7,
    "timeout": 0.7,
    "off_road": 1.0,
    "speeding": 0.8,
}
INFRACTIONS = (
    "vehicle_collisions",
    "static_collisions",
    "red_lights",
    "timeouts",
    "off_road_s",
    "speeding_s",
)

#: prefix of the per-episode columns of the ``drivelab.metrics`` plugins' numbers
PLUGIN = "plugin:"
#: the keys of every table :func:`aggregate` writes (a metric plugin names others)
BUILT_IN = (
    "driving_score",
    "driving_score_std",
    "success_rate",
    "route_completion",
    "infraction_score",
    "crash_rate",
    "overtime_rate",
    "other_rate",
    "vehicle_collision_rate",
    "static_collision_rate",
    "off_road_rate",
    "infractions",
    "infractions_per_km",
    "km_driven",
    "avg_reward",
    "avg_time",
    "avg_wall_time",
    "episodes",
    "multi_ability",
    "abilities_evaluated",
    "abilities_missing",
)


def _check_summary(summary: Mapping[str, Any]) -> None:
    missing = [k for k in SUMMARY_KEYS if k not in summary]
    if missing:
        raise ValueError(
            f"episode summary lacks {missing}; every summary needs "
            f"{list(SUMMARY_KEYS)} (drivelab.eval.metrics.SUMMARY_KEYS)"
        )
    if int(summary["steps"]) <= 0:
        raise ValueError(f"episode summary has steps={summary['steps']}; it must be > 0")


def _counts(summary: Mapping[str, Any], sim_hz: float) -> dict[str, float]:
    """Infraction counts of one episode (seconds for the time-based ones)."""
    vehicle = summary.get("vehicle_collisions")
    static = summary.get("static_collisions")
    return {
        "vehicle_collisions": int(bool(summary["crashed"])) if vehicle is None else int(vehicle),
        "static_collisions": int(bool(summary["hit_static"])) if static is None else int(static),
        "red_lights": int(summary["red_light"]),
        "timeouts": int(bool(summary["timed_out"])),
        "off_road_s": float(summary["off_road_steps"]) / sim_hz,
        "speeding_s": float(summary["speeding_steps"]) / sim_hz,
    }


def episode_penalties(
    summary: Mapping[str, Any],
    penalties: Mapping[str, float] | None = None,
    sim_hz: float = SIM_HZ,
    speeding_event_s: float = SPEEDING_EVENT_S,
) -> dict[str, float]:
    """The multiplicative factor of each penalty for one episode (1.0 = no infraction)."""
    _check_summary(summary)
    p = {**DEFAULT_PENALTIES, **(penalties or {})}
    unknown = set(p) - set(DEFAULT_PENALTIES)
    if unknown:
        raise ValueError(
            f"unknown penalty keys {sorted(unknown)}; known: {sorted(DEFAULT_PENALTIES)}"
        )
    c = _counts(summary, sim_hz)
    off_road_fraction = min(1.0, float(summary["off_road_steps"]) / float(summary["steps"]))
    speeding_events = (
        math.ceil(c["speeding_s"] / speeding_event_s - 1e-9) if c["speeding_s"] > 0 else 0
    )
    return {
        "vehicle": p["vehicle"] ** c["vehicle_collisions"],
        "static": p["static"] ** c["static_collisions"],
        "red_light": p["red_light"] ** c["red_lights"],
        "timeout": p["timeout"] ** c["timeouts"],
        "off_road": max(0.0, 1.0 - p["off_road"] * off_road_fraction),
        "speeding": p["speeding"] ** speeding_events,
    }


def episode_driving_score(
    summary: Mapping[str, Any],
    penalties: Mapping[str, float] | None = None,
    sim_hz: float = SIM_HZ,
    speeding_event_s: float = SPEEDING_EVENT_S,
) -> float:
    """Driving Score of one episode in [0, 100]: ``100 * RC * prod(penalty factors)``.

    ``penalties`` overrides entries of :data:`DEFAULT_PENALTIES` (e.g. from YAML).
    """
    rc = min(1.0, max(0.0, float(summary["route_completion"])))
    return 100.0 * rc * episode_infraction_score(summary, penalties, sim_hz, speeding_event_s)


def episode_infraction_score(
    summary: Mapping[str, Any],
    penalties: Mapping[str, float] | None = None,
    sim_hz: float = SIM_HZ,
    speeding_event_s: float = SPEEDING_EVENT_S,
) -> float:
    """CARLA's infraction score of one episode in [0, 1]: the product of the penalty factors
    (DS = 100 * RC * IS per episode; BYOL-Drive's IS column averages it over routes)."""
    return float(
        np.prod(list(episode_penalties(summary, penalties, sim_hz, speeding_event_s).values()))
    )


def episode_outcome(
    summary: Mapping[str, Any], sim_hz: float = SIM_HZ, blocked_s: float = BLOCKED_S
) -> str:
    """``"success"``, ``"crash"``, ``"overtime"`` or ``"other"`` (exclusive, module docs)."""
    if bool(summary["success"]):
        return "success"
    if (
        bool(summary["crashed"])
        or bool(summary["hit_static"])
        or summary.get("vehicle_collisions")
        or summary.get("static_collisions")
    ):
        return "crash"
    blocked = (
        bool(summary.get("blocked", False))
        or float(summary.get("blocked_steps", 0) or 0) >= blocked_s * sim_hz
    )
    if bool(summary["timed_out"]) or blocked:
        return "overtime"
    return "other"


def _distance_m(summary: Mapping[str, Any]) -> float:
    if summary.get("distance") is not None:
        return float(summary["distance"])
    if summary.get("route_length") is not None:
        return float(summary["route_length"]) * min(1.0, max(0.0, summary["route_completion"]))
    return float("nan")


def _table(
    summaries: Sequence[Mapping[str, Any]],
    penalties: Mapping[str, float] | None,
    sim_hz: float,
    speeding_event_s: float,
    blocked_s: float,
    metrics: Mapping[str, Metric],
) -> pd.DataFrame:
    scoring = Scoring(penalties, sim_hz, speeding_event_s, blocked_s)
    rows = []
    for s in summaries:
        _check_summary(s)
        rows.append(
            {
                "scenario": str(s["scenario"]),
                "ability": str(s["ability"]),
                "driving_score": episode_driving_score(s, penalties, sim_hz, speeding_event_s),
                "infraction_score": episode_infraction_score(
                    s, penalties, sim_hz, speeding_event_s
                ),
                "route_completion": min(1.0, max(0.0, float(s["route_completion"]))),
                "outcome": episode_outcome(s, sim_hz, blocked_s),
                "vehicle_crash": bool(s["crashed"]) or bool(s.get("vehicle_collisions")),
                "static_crash": bool(s["hit_static"]) or bool(s.get("static_collisions")),
                "off_road": float(s["off_road_steps"]) > 0,
                "reward": float(s["reward"]),
                "sim_time": float(s["steps"]) / sim_hz,
                "wall_time": float(s["wall_time"]),
                "distance_m": _distance_m(s),
                **_counts(s, sim_hz),
                # the plugins' numbers apart from the columns above, whatever their names
                **{f"{PLUGIN}{k}": v for k, v in episode_numbers(s, scoring, metrics).items()},
            }
        )
    return pd.DataFrame(rows)


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    return x


def _group_metrics(df: pd.DataFrame, plugin_names: Sequence[str] = ()) -> dict[str, Any]:
    n = len(df)
    outcome = df["outcome"]
    km = float(df["distance_m"].sum()) / 1000.0 if df["distance_m"].notna().all() else None
    totals = {k: float(df[k].sum()) for k in INFRACTIONS}
    for k in ("vehicle_collisions", "static_collisions", "red_lights", "timeouts"):
        totals[k] = int(totals[k])
    per_km = {k: v / km for k, v in totals.items()} if km else None
    return {
        "driving_score": float(df["driving_score"].mean()),
        "driving_score_std": float(df["driving_score"].std(ddof=0)),
        "success_rate": float((outcome == "success").mean()),
        "route_completion": float(df["route_completion"].mean()),
        "infraction_score": float(df["infraction_score"].mean()),
        **{name: float(df[f"{PLUGIN}{name}"].mean()) for name in plugin_names},
        "crash_rate": float((outcome == "crash").mean()),
        "overtime_rate": float((outcome == "overtime").mean()),
        "other_rate": float((outcome == "other").mean()),
        "vehicle_collision_rate": float(df["vehicle_crash"].mean()),
        "static_collision_rate": float(df["static_crash"].mean()),
        "off_road_rate": float(df["off_road"].mean()),
        "infractions": totals,
        "infractions_per_km": per_km,
        "km_driven": km,
        "avg_reward": float(df["reward"].mean()),
        "avg_time": float(df["sim_time"].mean()),
        "avg_wall_time": float(df["wall_time"].mean()),
        "episodes": int(n),
    }


def aggregate(
    summaries: Iterable[Mapping[str, Any]],
    penalties: Mapping[str, float] | None = None,
    sim_hz: float = SIM_HZ,
    speeding_event_s: float = SPEEDING_EVENT_S,
    blocked_s: float = BLOCKED_S,
) -> dict[str, Any]:
    """``{"overall": {...}, "per_scenario": {name: {...}}, "per_ability": {name: {...}}}``.

    Every table has ``driving_score`` (mean DS, 0-100), ``success_rate``,
    ``route_completion``, ``infraction_score`` (mean product of the penalty factors, 0-1),
    the mean of every number of the installed per-episode ``drivelab.metrics`` plugins
    (:mod:`drivelab.eval.metric`; e.g. ``weighted_driving_score``),
    ``crash_rate``, ``overtime_rate`` (fractions in [0, 1]) and
    ``episodes``, plus ``driving_score_std``, ``other_rate``, per-kind collision rates,
    ``off_road_rate``, ``infractions`` (totals; off-road and speeding in seconds),
    ``infractions_per_km`` and ``km_driven`` (None unless every summary has ``distance`` or
    ``route_length``), ``avg_reward``, ``avg_time`` (simulated seconds per episode, the
    STF-SAC "test time") and ``avg_wall_time``. ``overall`` adds ``multi_ability`` (mean
    success rate over the abilities present; ``abilities_evaluated`` says how many of the
    five that is, ``abilities_missing`` which are absent). JSON-ready: NaN becomes None.
    """
    summaries = list(summaries)
    if not summaries:
        raise ValueError("aggregate() needs at least one episode summary")
    metrics = {n: m for n, m in installed().items() if m.episode is not None}
    names = [name for m in metrics.values() for name in m.names]
    clash = sorted(set(names) & (set(BUILT_IN) | set(INFRACTIONS))) + sorted(
        n for n in set(names) if names.count(n) > 1
    )
    if clash:
        offered = {n: [k for k, m in metrics.items() if n in m.names] for n in clash}
        raise PluginError(
            f"drivelab.metrics: the numbers {clash} are built into drivelab's tables or "
            f"offered twice ({offered}); a metric plugin must name numbers of its own."
        )
    df = _table(summaries, penalties, sim_hz, speeding_event_s, blocked_s, metrics)
    overall = _group_metrics(df, names)
    per_scenario = {name: _group_metrics(g, names) for name, g in df.groupby("scenario", sort=True)}
    per_ability = {name: _group_metrics(g, names) for name, g in df.groupby("ability", sort=True)}
    present = [a for a in ABILITIES if a in per_ability]
    overall["multi_ability"] = (
        float(np.mean([per_ability[a]["success_rate"] for a in present])) if present else None
    )
    overall["abilities_evaluated"] = len(present)
    overall["abilities_missing"] = [a for a in ABILITIES if a not in per_ability]
    return _clean({"overall": overall, "per_scenario": per_scenario, "per_ability": per_ability})


# ---------------------------------------------------------------------- open loop


def _headings(traj: np.ndarray) -> np.ndarray:
    """Heading of each waypoint from the step that reaches it (the origin before the first);
    a standing step keeps the previous heading (0 for the first)."""
    prev = np.concatenate([np.zeros_like(traj[:, :1]), traj[:, :-1]], axis=1)
    d = traj - prev
    moving = np.linalg.norm(d, axis=-1) > 1e-3
    head = np.arctan2(d[..., 1], d[..., 0])
    out = np.zeros(traj.shape[:2])
    last = np.zeros(traj.shape[0])
    for h in range(traj.shape[1]):
        last = np.where(moving[:, h], head[:, h], last)
        out[:, h] = last
    return out


def boxes_overlap(
    ca: np.ndarray,
    ha: np.ndarray,
    la: np.ndarray,
    wa: np.ndarray,
    cb: np.ndarray,
    hb: np.ndarray,
    lb: np.ndarray,
    wb: np.ndarray,
) -> np.ndarray:
    """Separating-axis test of oriented rectangles (centres ``[..., 2]``, headings, full
    lengths and widths; all broadcastable) -> bool ``[...]``."""
    ua = np.stack([np.cos(ha), np.sin(ha)], -1)
    va = np.stack([-np.sin(ha), np.cos(ha)], -1)
    ub = np.stack([np.cos(hb), np.sin(hb)], -1)
    vb = np.stack([-np.sin(hb), np.cos(hb)], -1)
    d = cb - ca
    separated = np.zeros(np.broadcast_shapes(d.shape[:-1], np.shape(la), np.shape(lb)), bool)
    for axis in (ua, va, ub, vb):
        proj_a = la / 2 * np.abs((ua * axis).sum(-1)) + wa / 2 * np.abs((va * axis).sum(-1))
        proj_b = lb / 2 * np.abs((ub * axis).sum(-1)) + wb / 2 * np.abs((vb * axis).sum(-1))
        separated |= np.abs((d * axis).sum(-1)) > proj_a + proj_b
    return ~separated


def open_loop_metrics(
    pred: np.ndarray,
    target: np.ndarray,
    mask: np.ndarray | None = None,
    neighbours_future: np.ndarray | None = None,
    dt: float = 0.5,
    ego_length: float = 5.0,
    ego_width: float = 2.0,
) -> dict[str, Any]:
    """Open-loop planning metrics over N samples.

    Args:
        pred, target: ``[N, H, 2]`` ego-frame waypoints (x forward, y left, m), waypoint k at
            ``(k + 1) * dt`` s.
        mask: ``[N, H]`` True where the target is real (:func:`drivelab.sim.record.
            future_waypoints`); default all True.
        neighbours_future: ``[N, H, M, F]`` logged neighbours at each waypoint's time in the
            same ego frame, columns (present, x, y[, heading[, length[, width]]]) as from
            :func:`drivelab.sim.record.future_neighbours`; missing columns default to
            heading 0, length 5 m, width 2 m.
        ego_length, ego_width: the ego box placed at every predicted waypoint, heading along
            the predicted motion.

    Returns:
        ``l2_per_step`` (mean L2 at each horizon step, list of H), ``l2`` (dict
        ``"0.5s" -> value``), ``l2_avg`` (mean of ``l2_per_step``: TEX-Drive's "Avg. L2"),
        ``l2_mean`` (mean over every valid waypoint: Bench2Drive's L2 Error; equal to
        ``l2_avg`` when every waypoint is valid), ``ade`` (mean per-sample average
        displacement), ``fde`` (mean L2 at each sample's last valid step), ``samples``; with
        neighbours also ``collision_rate`` (the fraction of samples whose predicted ego box
        overlaps a present neighbour box at some valid step), ``collision_steps`` (per-step
        overlap rate among the samples valid at that step, list of H), ``collision`` (the
        same as ``"0.5s" -> value``) and ``collision_avg`` (their mean: TEX-Drive Table 5's
        "Avg." collision).
    """
    pred = np.asarray(pred, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if pred.shape != target.shape or pred.ndim != 3 or pred.shape[-1] != 2:
        raise ValueError(
            f"pred and target must both be [N, H, 2], got {pred.shape} and {target.shape}"
        )
    n, h = pred.shape[:2]
    mask = np.ones((n, h), bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (n, h):
        raise ValueError(f"mask must be [N, H] = {[n, h]}, got {list(mask.shape)}")
    err = np.linalg.norm(pred - target, axis=-1)  # [N, H]
    valid_n = mask.any(axis=1)
    with np.errstate(invalid="ignore"):
        per_step = np.where(mask.any(0), (err * mask).sum(0) / np.maximum(mask.sum(0), 1), np.nan)
        ade = ((err * mask).sum(1) / np.maximum(mask.sum(1), 1))[valid_n]
    last = h - 1 - np.argmax(mask[:, ::-1], axis=1)
    fde = err[np.arange(n), last][valid_n]
    out: dict[str, Any] = {
        "l2_per_step": [float(x) for x in per_step],
        "l2": {f"{(k + 1) * dt:g}s": float(per_step[k]) for k in range(h)},
        "l2_avg": float(np.nanmean(per_step)) if mask.any() else float("nan"),
        "l2_mean": float(err[mask].mean()) if mask.any() else float("nan"),
        "ade": float(ade.mean()) if len(ade) else float("nan"),
        "fde": float(fde.mean()) if len(fde) else float("nan"),
        "samples": int(n),
    }
    if neighbours_future is not None:
        nb = np.asarray(neighbours_future, dtype=np.float64)
        if nb.ndim != 4 or nb.shape[:2] != (n, h) or nb.shape[-1] < 3:
            raise ValueError(
                f"neighbours_future must be [N, H, M, >=3] with N, H = {n}, {h}, "
                f"got {list(nb.shape)}"
            )
        f = nb.shape[-1]
        present = nb[..., 0] > 0.5
        nb_head = nb[..., 3] if f > 3 else np.zeros(nb.shape[:3])
        nb_len = nb[..., 4] if f > 4 else np.full(nb.shape[:3], 5.0)
        nb_wid = nb[..., 5] if f > 5 else np.full(nb.shape[:3], 2.0)
        ego_head = _headings(pred)
        hit = boxes_overlap(
            pred[:, :, None, :],
            ego_head[:, :, None],
            ego_length,
            ego_width,
            nb[..., 1:3],
            nb_head,
            nb_len,
            nb_wid,
        )
        hit &= present & mask[:, :, None]
        step_hit = hit.any(axis=2)  # [N, H]
        out["collision_rate"] = float(step_hit.any(axis=1).mean()) if n else float("nan")
        with np.errstate(invalid="ignore"):
            steps = np.where(mask.any(0), step_hit.sum(0) / np.maximum(mask.sum(0), 1), np.nan)
        out["collision_steps"] = [float(x) for x in steps]
        out["collision"] = {f"{(k + 1) * dt:g}s": float(steps[k]) for k in range(h)}
        out["collision_avg"] = float(np.nanmean(steps)) if mask.any() else float("nan")
    return _clean(out)
