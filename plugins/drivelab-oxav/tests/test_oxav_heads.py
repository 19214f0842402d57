"""Per-source auxiliary heads (plugin drivelab-oxav, Open X-AV Sec. 3): contracts and errors."""

from __future__ import annotations

import pytest
import torch
from drivelab_oxav.heads import SourceHeads, occupancy

from drivelab.errors import CompositionError

SOURCES = {
    "target": {"labels": [], "role": "target"},
    "synth": {"labels": ["bev", "boxes"], "role": "aux"},
    "plan": {"labels": ["boxes"], "role": "aux"},
}


def _batch(b: int = 6):
    g = torch.Generator().manual_seed(0)
    source = torch.tensor([0, 1, 1, 2, 2, 0])[:b]
    boxes = torch.zeros(b, 3, 5)
    boxes[:, 0] = torch.tensor([1.0, 10.0, 3.0, 0.0, 5.0])
    return {
        "source": source,
        "has_bev": source == 1,
        "has_boxes": source >= 1,
        "bev": torch.rand(b, 6, 16, 16, generator=g),
        "boxes": boxes,
    }


def test_each_head_learns_only_from_its_own_sources_rows():
    heads = SourceHeads(SOURCES, dim=8, bev_size=8, box_grid=4)
    assert sorted(heads.heads) == ["plan_boxes", "synth_bev", "synth_boxes"]
    tokens = torch.randn(6, 4, 8, requires_grad=True)
    batch = _batch()
    terms = heads(batch, {"context": tokens})
    assert sorted(terms) == ["aux_plan_boxes", "aux_synth_bev", "aux_synth_boxes"]
    terms["aux_synth_bev"].backward()
    rows_with_grad = tokens.grad.abs().sum(dim=(1, 2)) > 0
    assert rows_with_grad.tolist() == [False, True, True, False, False, False]
    # another source's BEV does not move the synth term
    changed = dict(batch, bev=batch["bev"].clone())
    changed["bev"][[0, 3, 4, 5]] = 0.0
    again = heads(changed, {"context": tokens.detach()})
    torch.testing.assert_close(again["aux_synth_bev"], terms["aux_synth_bev"].detach())


def test_a_batch_without_a_sources_rows_gives_a_zero_term_with_a_graph():
    heads = SourceHeads(SOURCES, dim=8)
    tokens = torch.randn(2, 4, 8, requires_grad=True)
    batch = {k: v[[0, 5]] for k, v in _batch().items()}  # target rows only
    terms = heads(batch, {"context": tokens})
    assert all(float(v.detach()) == 0.0 for v in terms.values())
    sum(terms.values()).backward()  # still differentiable


def test_a_head_for_a_label_the_source_lacks_is_named():
    with pytest.raises(
        CompositionError,
        match="source 'plan' has labels \\['boxes'\\] but its 'bev' head needs bev",
    ):
        SourceHeads(SOURCES, dim=8, heads={"plan": ["bev"]})
    with pytest.raises(CompositionError, match="'nowhere' is not a source"):
        SourceHeads(SOURCES, dim=8, heads={"nowhere": ["bev"]})
    with pytest.raises(CompositionError, match="data=mixture"):
        SourceHeads({}, dim=8)


def test_occupancy_puts_each_centre_in_its_cell():
    boxes = torch.zeros(1, 3, 5)
    boxes[0, 0] = torch.tensor([1.0, 0.0, 0.0, 0.0, 5.0])  # the ego's cell
    boxes[0, 1] = torch.tensor([1.0, 47.0, -31.0, 0.0, 5.0])  # far ahead, far right
    boxes[0, 2] = torch.tensor([0.0, 20.0, 0.0, 0.0, 5.0])  # absent
    occ = occupancy(boxes, 8, (-16.0, 48.0, -32.0, 32.0))[0, 0]
    assert occ.sum() == 2
    assert occ[2, 4] == 1  # x bin (0 + 16) / 8 = 2, y bin (0 + 32) / 8 = 4
    assert occ[7, 0] == 1
