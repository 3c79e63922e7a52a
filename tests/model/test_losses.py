"""Matching and losses: Hungarian assignment, map point-order invariance, winner-takes-all, masks."""

from __future__ import annotations

import pytest
import torch

from united.model.losses import UniTeDCriterion, gaussian_focal_loss, sigmoid_focal_loss
from united.model.matching import hungarian, map_permutations, nearest_anchor
from united.model.normalize import AnchorNormalizer, encode_box
from united.model.tasks import flavour_tasks
from united.utils.instantiate import network_config

torch.manual_seed(0)


def criterion() -> UniTeDCriterion:
    """The criterion of the trajectory flavour with the ranges and weights of conf/model/net."""
    net = network_config()
    return UniTeDCriterion(AnchorNormalizer(**net["normalizer"]), flavour_tasks("trajectory"), net["loss_weights"])


def test_hungarian_picks_the_obvious_assignment():
    cost = torch.tensor([[9.0, 1.0, 9.0], [1.0, 9.0, 9.0], [9.0, 9.0, 9.0], [9.0, 9.0, 1.0]])
    rows, cols = hungarian(cost)
    assert dict(zip(rows.tolist(), cols.tolist())) == {0: 1, 1: 0, 3: 2}


def test_focal_losses_match_their_formulas():
    logits, target = torch.tensor([2.0, -1.0]), torch.tensor([1.0, 0.0])
    p = logits.sigmoid()
    manual = -0.25 * (1 - p[0]) ** 2 * p[0].log() - 0.75 * p[1] ** 2 * (1 - p[1]).log()
    torch.testing.assert_close(sigmoid_focal_loss(logits, target), manual)
    manual_g = -(p[0].log()) * (1 - p[0]) ** 2 - (1 - p[1]).log() * p[1] ** 2
    torch.testing.assert_close(gaussian_focal_loss(logits, target), manual_g)


def test_map_permutations_cover_reversal_and_shifts():
    line = torch.randn(1, 20, 2)
    ring = torch.randn(1, 20, 2)
    ring[0, -1] = ring[0, 0]
    orders, valid = map_permutations(torch.cat([line, ring]), torch.tensor([0, 1]))
    assert valid.sum(1).tolist() == [2, 38]
    torch.testing.assert_close(orders[0, 1], line[0].flip(0))
    shifted = torch.cat([ring[0, 3:19], ring[0, :3], ring[0, 3:4]])
    assert any(torch.equal(o, shifted) for o in orders[1, valid[1]])


def map_batch(points, labels):
    return {"gt_map_points": points, "gt_map_labels": labels, "gt_map_mask": torch.ones(labels.shape, dtype=bool)}


def test_map_loss_is_invariant_to_gt_point_order():
    crit = criterion()
    s = torch.linspace(-5, 5, 20)
    line = torch.stack([s, 0.1 * s**2], -1)
    angle = torch.linspace(0, 2 * torch.pi, 20)
    ring = torch.stack([3 * angle.cos() + 8, 2 * angle.sin()], -1)  # closed: last point repeats the first
    gt = torch.stack([line, ring])[None]
    labels = torch.tensor([[0, 1]])
    pred = {"logits": torch.randn(1, 3, 3), "anchor": torch.stack([line + 0.3, ring.roll(5, 0) * 1.1, line * 2])[None]}
    base = crit.map("map", {"map": pred}, map_batch(gt, labels))
    ring_shifted = torch.cat([ring[7:19], ring[:7], ring[7:8]])
    for variant in (
        torch.stack([line.flip(0), ring]),
        torch.stack([line, ring_shifted]),
        torch.stack([line, ring_shifted.flip(0)]),
    ):
        other = crit.map("map", {"map": pred}, map_batch(variant[None], labels))
        for k in base:
            torch.testing.assert_close(other[k], base[k])
    # an open line is *not* cyclic: shifting it changes the loss
    line_shifted = torch.stack([line.roll(5, 0), ring])[None]
    assert not torch.allclose(
        crit.map("map", {"map": pred}, map_batch(line_shifted, labels))["map/pts"], base["map/pts"]
    )


def test_detection_matching_and_padding_mask():
    crit = criterion()
    gt_boxes = torch.tensor([[[10.0, 0, 0, 4, 2, 1.5, 0], [-10.0, 5, 0, 4, 2, 1.5, 0]]])
    vel = torch.zeros(1, 2, 2)
    batch = {
        "gt_boxes": gt_boxes,
        "gt_velocity": vel,
        "gt_labels": torch.tensor([[0, 5]]),
        "gt_agent_mask": torch.tensor([[True, True]]),
        "gt_agent_future": torch.zeros(1, 2, 12, 2),
        "gt_agent_future_mask": torch.ones(1, 2, 12, dtype=bool),
    }
    enc = encode_box(gt_boxes, vel)[0]
    anchor = torch.stack([enc[1] + 0.01, torch.full((11,), 30.0), enc[0] - 0.01])[None]
    logits = torch.full((1, 3, 10), -4.0)
    b, rows, cols = crit.match_agents({"logits": logits, "anchor": anchor}, batch)
    assert dict(zip(rows.tolist(), cols.tolist())) == {0: 1, 2: 0}
    # a padded GT is ignored whatever it holds
    padded = {k: torch.cat([v, v[:, :1] * 0 + 99], 1) if k.startswith("gt_") else v for k, v in batch.items()}
    padded["gt_agent_mask"] = torch.tensor([[True, True, False]])
    agent = {"logits": logits, "anchor": anchor, "quality": torch.zeros(1, 3, 2)}
    motion = {"trajs": torch.zeros(1, 3, 6, 12, 2), "logits": torch.zeros(1, 3, 6)}
    a, p = (crit.detection_and_motion("agent", {"agent": agent, "motion": motion}, gt) for gt in (batch, padded))
    for k in a:
        torch.testing.assert_close(a[k], p[k])


def test_motion_best_mode_and_planning_winner_takes_all():
    crit = criterion()
    anchors = torch.stack([torch.zeros(8, 2), torch.stack([torch.arange(1.0, 9), torch.zeros(8)], -1)])
    gt = torch.stack([torch.arange(1.0, 9) * 1.1, torch.zeros(8)], -1)[None]
    assert nearest_anchor(anchors[None], gt, torch.ones(1, 8, dtype=bool)).tolist() == [1]
    batch = {"gt_plan": torch.cat([gt, torch.zeros(1, 8, 1)], -1), "gt_plan_mask": torch.ones(1, 8, dtype=bool)}
    pred = {"logits": torch.tensor([[[0.0], [0.0]]]), "anchor": torch.stack([anchors[0] + 50, gt[0]])[None]}
    out = crit.trajectory("plan", {"plan": pred}, batch, anchors)
    assert float(out["plan/reg"]) == 0.0  # L1 only on the winner (index 1), which is exact
    pred["logits"] = torch.tensor([[[-5.0], [5.0]]])
    assert float(crit.trajectory("plan", {"plan": pred}, batch, anchors)["plan/cls"]) < float(out["plan/cls"])
    # an all-invalid sample contributes nothing
    batch["gt_plan_mask"] = torch.zeros(1, 8, dtype=bool)
    empty = crit.trajectory("plan", {"plan": pred}, batch, anchors)
    assert float(empty["plan/reg"]) == 0.0 and float(empty["plan/cls"]) == 0.0


def test_a_missing_loss_weight_is_named():
    net = network_config()
    weights = {k: v for k, v in net["loss_weights"].items() if k != "plan/cls"}
    with pytest.raises(ValueError, match="loss_weights has no 'plan/cls'"):
        UniTeDCriterion(AnchorNormalizer(**net["normalizer"]), flavour_tasks("trajectory"), weights)
