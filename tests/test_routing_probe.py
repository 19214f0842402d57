"""drivelab_tex.routing_probe: Eq. 4's statistics of an E-MoE checkpoint on a dataset split."""

from __future__ import annotations

import math

import torch

from drivelab.data import DrivingDataModule
from drivelab.training.imitation import ImitationModule
from drivelab_tex.routing_probe import probe

from test_chunks import MODELS, root, source, spec  # noqa: F401 - root is a fixture


def test_probe_reports_the_scores_softmax_sees(root):  # noqa: F811
    torch.manual_seed(0)
    module = ImitationModule(model=MODELS["ktp_emoe"], spec=spec(), optimizer={})
    dm = DrivingDataModule(source(root), batch_size=16, batching="chunks")
    res = probe(module, dm._loader("train", shuffle=False))
    assert res["windows"] == dm._datasets["train"].num_windows
    assert res["experts"] == 4 and len(res["memory_norms"]) == 4
    # orthogonal initial memories of norm sqrt(d) and cosine 0
    assert all(math.isclose(v, math.sqrt(32), rel_tol=1e-3) for v in res["memory_norms"])
    assert abs(res["memory_cos_mean"]) < 1e-5
    assert math.isclose(sum(res["top1_share"]), 1.0, abs_tol=1e-3)  # rounded to 4 digits
    assert res["top1_experts"] == sum(share > 0 for share in res["top1_share"])
    h = res["entropy_at_tau"]
    assert 0 <= h["0.1"] < h["0.5"] < h["1.0"] <= 1  # a lower tau sharpens the same scores


def test_probe_refuses_a_planner_that_is_not_emoe(root):  # noqa: F811
    import pytest

    module = ImitationModule(model=MODELS["default"], spec=spec(), optimizer={})
    dm = DrivingDataModule(source(root), batch_size=16, batching="chunks")
    with pytest.raises(ValueError, match="not E-MoE"):
        probe(module, dm._loader("train", shuffle=False))
