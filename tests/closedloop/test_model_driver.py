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
from united.closedloop.controller import waypoint_speed
from united.closedloop.diagnose import logged_frames, speed_table
from united.closedloop.routes import build_route, synthetic_routes
from united.closedloop.runner import DriveSettings, drive_route
from united.data.synthetic.groundtruth import SceneGroundTruth
from united.data.synthetic.render import SceneRenderer
from united.data.synthetic.rigs import rig_cameras
from united.data.synthetic.world import simulate

SPEC = synthetic_routes(120, 0, "val", 1, 20.0)[0]


pytestmark = pytest.mark.usefixtures("one_thread")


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
    torch.randn(1000)  # the global generator moves on; a reset stream draws its own noise again
    for plan, again in zip(plans, (planner.plan(frame) for frame in frames(3))):
        np.testing.assert_array_equal(plan.trajectory, again.trajectory)


def test_model_drives_a_route_to_its_end():
    record = drive_route(SPEC, ModelDriver(tiny_planner("trajectory")), DriveSettings(image_size=HW, min_timeout=1.0))
    assert record["status"] != "Started" and 0.0 <= record["scores"]["score_route"] <= 100.0
    assert record["meta"]["duration_game"] > 0


class Spy(ModelDriver):
    """The tiny planner, recording whether each frame started a new stream."""

    def __init__(self) -> None:
        super().__init__(tiny_planner("trajectory"))
        self.starts = []

    def act(self, frame):
        self.starts.append(self.planner.start)
        return super().act(frame)


def test_frame_log_holds_one_record_per_plan_with_the_candidates():
    frames = []
    record = drive_route(SPEC, Spy(), DriveSettings(image_size=HW, min_timeout=1.0), frames)
    assert len(frames) == int(np.ceil(record["meta"]["duration_game"] / 0.5 - 1e-6))
    assert [f["time"] for f in frames] == pytest.approx(2.0 + 0.5 * np.arange(len(frames)))
    for f in frames:
        assert f["fed_speed"] == pytest.approx(f["speed"], abs=1e-5)  # measured: fed as driven
        assert 0.0 <= f["brake"] <= 1.0 and 0.0 <= f["score"] <= 1.0
        assert f["score"] == pytest.approx(max(f["stop_score"], f["go_score"]))
        assert f["plan_length"] > f["first_waypoint"] > 0


def test_ego_status_ablations_feed_zeros_or_the_logged_expert_and_memory_resets():
    world = build_route(SPEC)[0]
    logged = [world.snapshot()]  # what the generated scene logs: the expert every 0.5 s from the route start
    for _ in range(4):
        for _ in range(5):
            world.step()
        logged.append(world.snapshot())
    spy, frames = Spy(), []
    drive_route(SPEC, spy, DriveSettings(image_size=HW, min_timeout=1.0, ego_status="expert"), frames)
    n = min(len(frames), len(logged))
    assert [f["fed_speed"] for f in frames[:n]] == pytest.approx([s.ego_velocity[0] for s in logged[:n]], abs=1e-5)
    assert [f["fed_acceleration"] for f in frames[:n]] == pytest.approx(
        [s.ego_acceleration[0] for s in logged[:n]], abs=1e-5
    )
    assert any(abs(f["fed_speed"] - f["speed"]) > 0.1 for f in frames)  # the model's own drive differs
    assert spy.starts == [True] + [False] * (len(frames) - 1)

    spy, frames = Spy(), []
    drive_route(SPEC, spy, DriveSettings(image_size=HW, min_timeout=1.0, ego_status="zero", reset_memory=True), frames)
    assert all(f["fed_speed"] == 0 and f["fed_acceleration"] == 0 for f in frames)
    assert max(f["speed"] for f in frames) > 1.0 and all(spy.starts)
    with pytest.raises(ValueError, match="ego_status"):
        DriveSettings(ego_status="logged")


class LoggedScene:
    """A FrameSource of one scene: the route's world driven by the expert, as the generator logs it."""

    def __init__(self, n: int) -> None:
        world, _ = build_route(SPEC)
        snaps = simulate(world, n + 8, warmup_s=0.0)  # build_route warmed it up: the route's frames, then 4 s
        cameras = rig_cameras("nuscenes6", HW)
        renderer, truth = SceneRenderer(world.network, cameras), SceneGroundTruth(world, snaps, SPEC.scene)
        self.frames = [truth.frame(i, replace(cameras, images=renderer.render(snaps[i]))) for i in range(n)]

    def num_frames(self, scene: str) -> int:
        return len(self.frames)

    def load_frame(self, scene: str, index: int):
        return self.frames[index]


def test_logged_frames_stream_the_scene_with_the_expert_speed_and_bin_by_ego_speed():
    spy, source = Spy(), LoggedScene(3)
    records = logged_frames(spy, source, [SPEC.scene])
    assert spy.starts == [True, False, False]  # one stream per scene
    for record, frame in zip(records, source.frames):
        future = frame.ego_future.poses[frame.ego_future.valid]
        assert record["speed"] == pytest.approx(frame.ego.velocity[0])
        assert len(future) == 8 and record["expert_speed"] == pytest.approx(waypoint_speed(future))
    table = speed_table(
        [
            {"speed": 0.2, "fed_speed": 0.2, "plan_speed": 0.1, "expert_speed": 3.0},
            {"speed": 0.3, "fed_speed": 0.3, "plan_speed": 2.0, "expert_speed": 0.0},
            {"speed": 6.0, "fed_speed": 6.0, "plan_speed": 6.5, "expert_speed": 6.0},
        ]
    )
    assert list(table) == ["0-0.5 m/s", "5-8 m/s"]
    assert table["0-0.5 m/s"]["frames"] == 2 and table["0-0.5 m/s"]["stop plans %"] == pytest.approx(50.0)
    assert table["0-0.5 m/s"]["expert stops %"] == pytest.approx(50.0)
    assert table["5-8 m/s"]["plan speed"] == pytest.approx(6.5)
