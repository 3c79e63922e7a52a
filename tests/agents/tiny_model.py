"""A tiny untrained UniTeD behind ``ModelPlanner`` (seeded: the same weights on every call)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
from omegaconf import OmegaConf

from united.agents.model import ModelPlanner
from united.utils.instantiate import build_network

HW = (32, 64)


def build_planner(flavour: str, views: int) -> ModelPlanner:
    torch.manual_seed(0)
    g = np.random.default_rng(0)
    forward = lambda n, p, step: np.stack(
        [np.outer(g.uniform(0.5, 1.5, n), np.arange(1, p + 1)) * step, np.zeros((n, p))], -1
    ).astype(np.float32)
    agent = np.zeros((6, 11), np.float32)
    agent[:, 3:6], agent[:, 7] = np.log([1.9, 4.5, 1.6]), 1.0
    anchors = {"agent": agent, "map": forward(4, 20, 1.0) - [10, 0]}
    anchors.update(
        {"plan": forward(4, 8, 4.0)}
        if flavour == "trajectory"
        else {"path": forward(4, 20, 1.0), "traj": forward(4, 6, 4.0)}
    )
    net = build_network(
        anchors,
        planning_flavour=flavour,
        dim=32,
        num_blocks=1,
        num_heads=4,
        num_views=views,
        image_hw=HW,
        backbone={"name": "resnet10t"},
        memory={"queue_len": 3},
        memory_topk={k: 2 for k in anchors},
    )
    return ModelPlanner(SimpleNamespace(net=net), OmegaConf.create({"data": {"image_hw": list(HW)}}))
