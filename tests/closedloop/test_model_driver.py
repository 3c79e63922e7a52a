"""The model in the loop: an (untrained, tiny) UniTeD plans from the rendered cameras with its memory carried,
in both planning flavours, and drives a route to its end."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from tests.agents.tiny_model import HW, build_planner
from united.agents.model import ModelPlanner, frame_batch
from united.closedloop.agents import ModelDriver
from united.closedloop.routes import build_route, synthetic_routes
from united.closedloop.runner import DriveSettings, drive_route
from united.data.synthetic.groundtruth import SceneGroundTruth
from united.data.synthetic.render import SceneRenderer
from united.data.synthetic.rigs import rig_cameras

SPEC = synthetic_routes(120, 0, "val", 1, 20.0)[0]


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny ops: one intra-op thread is faster on the shared machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny_planner(flavour: str) -> ModelPlanner:
    return build_planner(flavour, 6)


def frames(n: int):
    world, _ = build_route(SPEC)
    cameras = rig_cameras("nuscenes6", HW)
    renderer, truth = SceneRenderer(world.network, cameras), SceneGroundTruth(world, [], SPEC.scene)
    for _ in range(n):
        snap = world.snapshot()
        truth.snaps = [snap]
        yield truth.frame(0, replace(cameras, images=renderer.render(snap)))
        for _ in range(5):
            world.step()


@pytest.mark.parametrize("flavour", ["trajectory", "path_speed"])
def test_streaming_plans_carry_the_memory(flavour):
    planner = tiny_planner(flavour)
    plans, starts = [], []
    for frame in frames(3):
        starts.append(bool(frame_batch(frame, HW, planner.start)["scene_start"][0]))
        plans.append(planner.plan(frame))
        assert planner.memory is not None
    assert starts == [True, False, False]  # memory resets at the route's first frame only
    for plan in plans:
        steps = 8 if flavour == "trajectory" else 6
        assert plan.trajectory.shape == (steps, 3) and np.isfinite(plan.trajectory).all()
        if flavour == "path_speed":
            assert plan.path.shape == (20, 2) and plan.speed.shape == (6,)
            assert plan.desired_speed() == pytest.approx(plan.speed.mean())
    planner.reset()
    assert planner.memory is None and planner.start


def test_model_drives_a_route_to_its_end():
    record = drive_route(SPEC, ModelDriver(tiny_planner("trajectory")), DriveSettings(image_size=HW, min_timeout=1.0))
    assert record["status"] != "Started" and 0.0 <= record["scores"]["score_route"] <= 100.0
    assert record["meta"]["duration_game"] > 0
