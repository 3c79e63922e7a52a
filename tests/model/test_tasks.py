"""Tasks are specs: the model, decoder, losses, memory and anchors tool read everything task-specific from
`united.model.tasks`, so a new task is one spec (plus its head / loss / anchor files)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tests.model.test_united import COUNTS, TINY, TOPK, assert_trains, make_anchors, make_batch
from united.anchors import collect
from united.model import tasks
from united.model.tasks import TASKS, flavour_tasks
from united.utils.instantiate import build_network


def test_every_flavour_names_known_tasks_and_perception_comes_first():
    for flavour, planning in tasks.FLAVOURS.items():
        specs = flavour_tasks(flavour)
        assert [s.name for s in specs] == ["agent", "map", *planning]
        assert [s.role for s in specs] == ["perception"] * 2 + ["planning"] * len(planning)
    with pytest.raises(ValueError, match="planning_flavour='speed'"):
        flavour_tasks("speed")
    with pytest.raises(ValueError, match="unknown task 'lane'"):
        tasks.task("lane")


def test_a_spec_is_checked_when_it_is_written():
    with pytest.raises(ValueError, match="role='control'"):
        dataclasses.replace(TASKS["plan"], role="control")
    with pytest.raises(ValueError, match="needs `outputs`"):
        dataclasses.replace(TASKS["map"], outputs=None)


def short_outputs(name: str, last: dict) -> dict:
    return {"short": tasks.trajectory_outputs(name, last)}


def test_a_new_planning_group_is_one_spec(monkeypatch):
    """A 2 s group beside the NAVSIM trajectory, added as a spec and a flavour only: the network builds its
    embedding, keypoints, heads, memory slots and ARS threshold, trains it with its own loss terms and predicts
    its own entry of "plan"."""
    short = dataclasses.replace(TASKS["plan"], name="short", anchor_gt=tasks.future_gt(4), outputs=short_outputs)
    monkeypatch.setitem(TASKS, "short", short)
    monkeypatch.setitem(tasks.FLAVOURS, "two_groups", ("plan", "short"))
    anchors = {**make_anchors(COUNTS), "short": make_anchors(COUNTS)["plan"][:5, :4]}
    torch.manual_seed(0)
    model = build_network(anchors, planning_flavour="two_groups", memory_topk={**TOPK, "short": 2}, **TINY)
    assert model.tasks == ("agent", "map", "plan", "short") and model.num_anchors("short") == 5
    assert model.ars.thresholds["short"] == model.ars.thresholds["plan"]
    assert model.decoders[0].heads[0]["short"].reg[-1].out_features == 4 * 2
    losses = assert_trains(model, make_batch(T=2))
    assert {"short/cls", "short/reg", "plan/cls", "plan/reg"} <= set(losses)
    assert model.criterion.weights["short/reg"] == model.criterion.weights["plan/reg"]
    plan = model.eval().predict(make_batch(T=2))["plan"]
    assert set(plan) == {"traj", "candidates", "scores", "short"} and plan["short"]["traj"].shape == (2, 4, 3)
    # two groups that write the same entries are refused, not overwritten
    monkeypatch.setitem(model.specs, "short", dataclasses.replace(short, outputs=tasks.trajectory_outputs))
    last = {t: {"anchor": torch.zeros(2, 5, 4, 2), "logits": torch.zeros(2, 5, 1)} for t in ("plan", "short")}
    with pytest.raises(ValueError, match=r"'short' gives the planning outputs \['candidates', 'scores', 'traj'\]"):
        model.plan_outputs(last)


@pytest.mark.parametrize("flavour", sorted(tasks.FLAVOURS))
def test_plan_entries_are_each_groups_best_candidate(flavour):
    """predict's "plan" as the metrics, agents and closed loop read it: "traj" (with yaw), "candidates" and "scores"
    from the trajectory group, and for path_speed the best "path" of its own group and the trajectory's "speed"."""
    model = build_network(make_anchors(COUNTS, flavour=flavour), planning_flavour=flavour, memory_topk=TOPK, **TINY)
    g = torch.Generator().manual_seed(0)
    last = {
        t: {
            "anchor": torch.randn(2, 5, model.anchor(t).shape[1], 2, generator=g),
            "logits": torch.randn(2, 5, 1, generator=g),
        }
        for t in model.plan_tasks
    }
    plan = model.plan_outputs(last)
    groups = {"traj": (model.plan_tasks[-1], "")}  # entry -> its group, the prefix of its candidates and scores
    if flavour == "path_speed":
        groups["path"] = ("path", "path_")
    keys = {key for entry, (_, p) in groups.items() for key in (entry, f"{p}candidates", f"{p}scores")}
    assert set(plan) == keys | ({"speed"} if flavour == "path_speed" else set())
    for entry, (group, prefix) in groups.items():
        cand, logits = last[group]["anchor"], last[group]["logits"][..., 0]
        torch.testing.assert_close(plan[f"{prefix}candidates"], cand)
        torch.testing.assert_close(plan[f"{prefix}scores"], logits.sigmoid())
        torch.testing.assert_close(plan[entry][..., :2], cand[torch.arange(2), logits.argmax(1)])
    torch.testing.assert_close(plan["traj"], tasks.yaw_from_waypoints(plan["traj"][..., :2]))


def test_the_anchors_tool_collects_every_spec(tiny_world):
    from united.data.synthetic import SyntheticSource

    gt = collect(SyntheticSource(tiny_world["root"]), "train", max_frames=3)
    assert set(gt) == set(TASKS)
    assert gt["agent"].shape[1:] == (6,) and gt["map"].shape[1:] == (20, 2)
    assert gt["plan"].shape[1:] == (8, 2) and gt["traj"].shape[1:] == (6, 2) and gt["path"].shape[1:] == (20, 2)
    assert len(gt["traj"]) >= len(gt["plan"]) > 0  # a 6-pose future is valid wherever the 8-pose one is
