"""The NAVSIM agent on navsim's AgentInput (faithful stand-ins) of the NAVSIM fixture log: the frames it builds are the
loader's, the history is streamed into the memory, and the result is navsim's Trajectory where navsim is installed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.agents import navsim_standins as nv
from tests.agents.tiny_model import HW, build_planner
from tests.fixtures import navsim_fixture as fx
from united.agents.model import frame_batch
from united.agents.navsim import SensorConfig, UniTeDAgent
from united.data.navsim import NavsimSource, Trajectory, TrajectorySampling
from united.data.sources import DataError

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    data = fx.write_navsim(tmp_path_factory.mktemp("navsim"), n_frames=16, with_map=False)
    source = NavsimSource(str(data["root"]), split_logs={"train": "mini"})
    scene = source.scenes("train")[2]
    start = [f["token"] for f in data["frames"]].index(scene.split("@")[1]) - 3
    return {
        "source": source,
        "scene": scene,
        "frames": data["frames"][start : start + 4],
        "blobs": data["root"] / "sensor_blobs" / "mini",
    }


def agent_input(log, config):
    return nv.agent_input(log["frames"], log["blobs"], config)


def test_agent_input_frames_are_the_loaders(log):
    agent = UniTeDAgent(planner=build_planner("trajectory", 8))
    ours = agent.frames(agent_input(log, agent.get_sensor_config()))
    loader = [log["source"].load_frame(log["scene"], k) for k in range(4)]
    current = np.linalg.inv(loader[-1].ego.ego2global)
    for a, b in zip(ours, loader):
        assert a.cameras.names == b.cameras.names
        np.testing.assert_allclose(a.cameras.intrinsics, b.cameras.intrinsics, atol=1e-5)
        np.testing.assert_allclose(a.cameras.cam2ego, b.cameras.cam2ego, atol=1e-6)
        np.testing.assert_array_equal(a.cameras.images, b.cameras.images)
        np.testing.assert_allclose(a.ego.ego2global, current @ b.ego.ego2global, atol=1e-5)  # current rear axle
        np.testing.assert_allclose(a.ego.velocity, b.ego.velocity)
        np.testing.assert_allclose(a.ego.acceleration, b.ego.acceleration)
        assert a.ego.command == b.ego.command
        assert a.timestamp - ours[-1].timestamp == pytest.approx(b.timestamp - loader[-1].timestamp)
    ours_batch, loader_batch = frame_batch(ours[-1], HW, True), frame_batch(loader[-1], HW, True)
    for key in ("img", "ego2img", "ego_status", "command"):
        torch.testing.assert_close(ours_batch[key], loader_batch[key], atol=1e-4, rtol=1e-5)


def recorder(planner):
    """Record the batches (and whether a memory came with them) that reach the network."""
    seen, predict = [], planner.net.predict
    planner.net.predict = lambda batch, memory=None, **kw: (
        seen.append((batch, memory is None)) or predict(batch, memory, **kw)
    )
    return seen


def test_compute_trajectory_streams_the_history_as_the_loader_frames(log):
    agent = UniTeDAgent(planner=build_planner("trajectory", 8))
    agent.initialize()
    seen, plans, plan = recorder(agent.planner), [], agent.planner.plan
    agent.planner.plan = lambda frame: plans.append(plan(frame)) or plans[-1]
    traj = agent.compute_trajectory(agent_input(log, agent.get_sensor_config()))
    assert isinstance(traj, Trajectory) and traj.poses.dtype == np.float32 and traj.poses.shape == (8, 3)
    assert (traj.trajectory_sampling.num_poses, traj.trajectory_sampling.interval_length) == (8, 0.5)
    np.testing.assert_allclose(traj.poses, plans[-1].trajectory, rtol=1e-6)  # the current frame's plan

    reference = build_planner("trajectory", 8)
    expected = recorder(reference)
    for k in range(4):
        reference.plan(log["source"].load_frame(log["scene"], k))
    assert [fresh for _, fresh in seen] == [True, False, False, False]  # memory carried over the 4 input frames
    assert [bool(b["scene_start"]) for b, _ in seen] == [bool(b["scene_start"]) for b, _ in expected]
    batches = [[b for b, _ in seen], [b for b, _ in expected]]
    for k, (ours, theirs) in enumerate(zip(*batches)):
        for key in ("img", "ego2img", "ego_status", "command"):
            torch.testing.assert_close(ours[key], theirs[key], atol=1e-4, rtol=1e-5)
        if k:  # the ego motion and the time between streamed frames, by which the memory is moved
            motion = [torch.linalg.inv(b[k - 1]["ego2global"][0, 0]) @ b[k]["ego2global"][0, 0] for b in batches]
            torch.testing.assert_close(motion[0], motion[1], atol=1e-5, rtol=0)
            dt = [float(b[k]["timestamp"] - b[k - 1]["timestamp"]) for b in batches]
            assert dt[0] == pytest.approx(dt[1])

    seen.clear()
    agent.history_frames = 0
    assert agent.get_sensor_config().cam_f0 == [3] and agent.get_sensor_config().lidar_pc is False
    agent.compute_trajectory(agent_input(log, agent.get_sensor_config()))
    assert len(seen) == 1 and bool(seen[0][0]["scene_start"])


def test_navsim_classes_where_installed(log, monkeypatch):
    nv.install(monkeypatch)
    agent = UniTeDAgent(
        planner=build_planner("trajectory", 8),
        trajectory_sampling=nv.TrajectorySampling(time_horizon=4, interval_length=0.5),
    )
    config = agent.get_sensor_config()
    assert isinstance(config, nv.SensorConfig) and config.get_sensors_at_iteration(0)[:2] == ["cam_f0", "cam_l0"]
    traj = agent.compute_trajectory(agent_input(log, config))
    assert type(traj) is nv.Trajectory and traj.trajectory_sampling == nv.TrajectorySampling(8, 4.0, 0.5)


def test_bad_inputs_are_named(log):
    with pytest.raises(ValueError, match="trajectory_sampling"):
        UniTeDAgent(planner=build_planner("trajectory", 8), trajectory_sampling=TrajectorySampling(10, None, 0.1))
    with pytest.raises(ValueError, match="history_frames"):
        UniTeDAgent(planner=build_planner("trajectory", 8), history_frames=4)
    with pytest.raises(ValueError, match="Bench2Drive-flavour"):
        UniTeDAgent(planner=build_planner("path_speed", 8)).initialize()
    agent = UniTeDAgent(planner=build_planner("trajectory", 8))
    only_current = SensorConfig(*[[3]] * 8, lidar_pc=False)
    with pytest.raises(ValueError, match="AgentInput frame 0: camera cam_f0 has no image"):
        agent.compute_trajectory(agent_input(log, only_current))
    bad = agent_input(log, agent.get_sensor_config())
    bad.ego_statuses[2].driving_command = np.array([1, 1, 0, 0])
    with pytest.raises(DataError, match="AgentInput frame 2: field 'driving_command' is not one-hot"):
        agent.compute_trajectory(bad)
