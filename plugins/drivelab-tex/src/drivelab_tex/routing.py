"""Expert-specialisation metrics of TEX-Drive Table 3 (Section 4.4), from closed-loop extras.

A ``drivelab.metrics`` plugin (:data:`SPECIALIZATION`, entry point ``specialization``): each
job's result.json holds these numbers under ``specialization``, and the report's
``kind: specialization`` table reads them by the names the metric declares.

Over the planning steps of each episode (the planner runs at 2 Hz; the steps in between
hold its output, so they are left out by the ``planned`` flag the evaluation records):

- *routing entropy*: the entropy of the routing probabilities R_t (Eq. 4, or the MoE gate's
  softmax) divided by log N, averaged over all planning steps (0: one expert, 1: uniform);
- *temporal persistence*: the mean length, in planning steps, of the runs of consecutive
  steps that share the same top-1 expert, over all runs of all episodes;
- *utilization entropy*: the normalised entropy (÷ log N) of how often each expert is
  active over the evaluation set. The paper says "activation frequencies"; drivelab counts
  every membership of the active top-K3 set (``active`` extras), or the top-1 expert when
  a planner logs no active set.
- *top-1 experts* (drivelab's addition, not in the paper): how many of the N experts are
  the top-1 at >= 1% of the planning steps; an entropy near 1 with two top-1 experts is a
  flat but collapsed router, not a uniform one.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from drivelab.eval.metric import Metric

ROUTING_KEY = "planner__routing"
ACTIVE_KEY = "planner__active"
PLANNED_KEY = "planned"


def normalised_entropy(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """H(p) / log N along ``axis`` (N = that axis' length; 0 for N = 1)."""
    p = np.asarray(p, np.float64)
    n = p.shape[axis]
    if n <= 1:
        return np.zeros(np.delete(p.shape, axis % p.ndim))
    p = p / np.clip(p.sum(axis=axis, keepdims=True), 1e-12, None)
    h = -(p * np.log(np.clip(p, 1e-12, None))).sum(axis=axis)
    return h / np.log(n)


def run_lengths(top1: np.ndarray) -> np.ndarray:
    """Lengths of the runs of equal consecutive values: [0, 0, 3, 0] -> [2, 1, 1]."""
    top1 = np.asarray(top1)
    if top1.size == 0:
        return np.zeros(0, int)
    change = np.flatnonzero(top1[1:] != top1[:-1]) + 1
    bounds = np.concatenate([[0], change, [top1.size]])
    return np.diff(bounds)


def planning_steps(arrays: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """The routing rows [T', N] of one episode's planning steps (None: no routing logged)."""
    if ROUTING_KEY not in arrays:
        return None
    routing = np.asarray(arrays[ROUTING_KEY], np.float64)
    if PLANNED_KEY in arrays:
        planned = np.asarray(arrays[PLANNED_KEY], bool).reshape(-1)[: len(routing)]
        routing = routing[planned]
    return routing


def specialization(episodes: Iterable[Mapping[str, np.ndarray]]) -> dict[str, float] | None:
    """Table 3's three numbers over episodes' extras; None if no episode logged routing."""
    entropies, runs = [], []
    usage: np.ndarray | None = None
    top1_usage: np.ndarray | None = None
    steps = 0
    for arrays in episodes:
        routing = planning_steps(arrays)
        if routing is None or len(routing) == 0:
            continue
        n = routing.shape[1]
        usage = np.zeros(n) if usage is None else usage
        entropies.append(normalised_entropy(routing))
        top1 = routing.argmax(axis=1)
        runs.append(run_lengths(top1))
        top1_usage = np.zeros(n) if top1_usage is None else top1_usage
        np.add.at(top1_usage, top1, 1)
        if ACTIVE_KEY in arrays:
            active = np.asarray(arrays[ACTIVE_KEY])
            if PLANNED_KEY in arrays:
                planned = np.asarray(arrays[PLANNED_KEY], bool).reshape(-1)[: len(active)]
                active = active[planned]
            np.add.at(usage, active.reshape(-1).astype(int), 1)
        else:
            np.add.at(usage, top1, 1)
        steps += len(routing)
    if usage is None:
        return None
    return {
        "routing_entropy": float(np.concatenate(entropies).mean()),
        "temporal_persistence": float(np.concatenate(runs).mean()),
        "utilization_entropy": float(normalised_entropy(usage)),
        "top1_experts": int((top1_usage >= 0.01 * top1_usage.sum()).sum()),
        "planning_steps": int(steps),
        "experts": int(len(usage)),
    }


#: Table 3 as a ``drivelab.metrics`` plugin: result.json's ``specialization``
SPECIALIZATION = Metric(
    names=("routing_entropy", "temporal_persistence", "utilization_entropy", "top1_experts"),
    extras=specialization,
    doc="TEX-Drive Table 3: expert specialisation from the routing extras",
)
