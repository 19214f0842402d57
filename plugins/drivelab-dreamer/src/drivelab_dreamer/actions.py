"""The discretised action table (Think2Drive Table 6, adapted to ContinuousAction).

Think2Drive drives CARLA with 30 (throttle, brake, steer) tuples. drivelab's scenarios take
ContinuousAction's ``[acc, steer]`` in [-1, 1] (highway-env maps it to +-5 m/s^2 and +-pi/4
rad), so throttle and brake fold into one signed ``acc`` and the table is the product of 6
accelerations and 5 steering values, 30 actions like the paper's:

- acc {-1, -0.6, -0.25, 0, 0.3, 0.6}: full braking (5 m/s^2) to moderate throttle; as the
  paper's table, more braking levels than throttle levels;
- steer {-0.06, -0.02, 0, 0.02, 0.06}: at 20 m/s, 0.02 (0.9 degrees of wheel angle) is a
  lane-keeping correction and 0.06 a lane change in about 2.5 s; highway-env's +-1 spans
  +-45 degrees, so a uniform policy over wider values leaves the road within a second or two
  (a 5-minute run with +-0.12 ended most early episodes off the road).

``model.planner.actions`` replaces the table (a list of [acc, steer] pairs).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product

import torch
from torch import Tensor

from drivelab.errors import CompositionError

ACC = (-1.0, -0.6, -0.25, 0.0, 0.3, 0.6)
STEER = (-0.06, -0.02, 0.0, 0.02, 0.06)
DEFAULT_TABLE = [[a, s] for a, s in product(ACC, STEER)]


def action_table(entries: Sequence[Sequence[float]] | None) -> Tensor:
    """The table ``[A, 2]``; an entry outside [-1, 1] or not a pair is refused."""
    rows = [list(map(float, e)) for e in (DEFAULT_TABLE if entries is None else entries)]
    bad = [(i, e) for i, e in enumerate(rows) if len(e) != 2 or any(abs(v) > 1.0 for v in e)]
    if bad:
        raise CompositionError(
            f"model.planner.actions: entries {bad[:5]} are not [acc, steer] pairs in [-1, 1] "
            f"(ContinuousAction's range); fix or drop them."
        )
    if len(rows) < 2:
        raise CompositionError("model.planner.actions needs at least 2 actions to choose from.")
    return torch.tensor(rows, dtype=torch.float32)


def nearest_index(table: Tensor, actions: Tensor) -> Tensor:
    """The table row of each applied action ``[..., 2]`` (exact for the planner's own)."""
    d = ((actions[..., None, :] - table) ** 2).sum(-1)
    return d.argmin(-1)
