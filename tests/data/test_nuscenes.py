"""nuScenes loader on a tiny version folder loaded through the real devkit."""

import json
import logging

import numpy as np
import pytest

from tests.fixtures import nuscenes_fixture as fx
from united.data.geometry import transform_points
from united.data.nuscenes import NuScenesSource, nuscenes_results, write_nuscenes_results
from united.data.schema import AGENT_CLASSES, MAP_CLASSES, Command, EgoFuture
from united.data.sources import DataError, command_from_future, stable_track_id
from united.metrics.detection import ATTRIBUTES


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return fx.write_nuscenes(tmp_path_factory.mktemp("nusc"))


@pytest.fixture(scope="module")
def source(data):
    return NuScenesSource(str(data["root"]), version=fx.VERSION)


def test_custom_and_official_splits(source):
    assert source.scenes("tiny_train") == ["scene-0001"] and source.scenes("tiny_val") == ["scene-0002"]
    assert source.scenes("mini_val") == []  # official names that this version does not hold
    assert source.num_frames("scene-0001") == 5
    with pytest.raises(DataError, match="nope"):
        source.scenes("nope")


def test_pose_cameras_and_motion_compensation(source):
    f = source.load_frame("scene-0001", 1)
    np.testing.assert_allclose(f.ego.ego2global, fx.ego2global(0.5), atol=1e-6)
    np.testing.assert_allclose(f.ego.velocity, [fx.SPEED, 0.0], atol=1e-4)
    np.testing.assert_allclose(f.ego.acceleration, 0.0, atol=1e-4)
    # the camera fired CAM_DT later, SPEED * CAM_DT further along: its extrinsic carries that offset
    np.testing.assert_allclose(f.cameras.cam2ego[0, :3, 3], [1.7 + fx.SPEED * fx.CAM_DT, 0, 1.5], atol=1e-4)
    np.testing.assert_allclose(f.cameras.intrinsics[0], fx.K)
    assert f.cameras.image_size == fx.IMAGE_HW
    np.testing.assert_array_equal(f.cameras.images[:, 5, 5, 0], [30 * (1 + i) for i in range(6)])
    assert f.timestamp == pytest.approx(fx.T0 * 1e-6 + 0.5)


def test_boxes_sizes_yaw_velocity_and_futures(source):
    f = source.load_frame("scene-0001", 1)
    labels = [AGENT_CLASSES[i] for i in f.agents.labels]
    assert labels == ["car", "pedestrian"]  # the animal has no detection class
    assert [ATTRIBUTES[i] for i in f.agents.attributes] == [fx.ATTRIBUTE_OF["inst_car"], fx.ATTRIBUTE_OF["inst_ped"]]
    assert f.agents.select(np.array([1])).attributes.tolist() == [ATTRIBUTES.index("pedestrian.moving")]
    from united.data.targets import agent_targets

    padded, _ = agent_targets(f.agents, (-50, 50, -50, 50), 4)  # the batch's gt_attributes, -1 padded
    assert padded["gt_attributes"].tolist() == [*f.agents.attributes.tolist(), -1, -1]
    car = f.agents.boxes[0]
    np.testing.assert_allclose(car[:2], fx.CAR_ROAD - [fx.SPEED * 0.5, 0], atol=1e-4)
    np.testing.assert_allclose(car[3:6], [4.6, 1.9, 1.6], atol=1e-6)  # w, l, h -> l, w, h
    assert car[6] == pytest.approx(fx.CAR_YAW_REL, abs=1e-5)
    ped_vel = np.array([[np.cos(-fx.YAW), -np.sin(-fx.YAW)], [np.sin(-fx.YAW), np.cos(-fx.YAW)]]) @ fx.PED_VEL
    np.testing.assert_allclose(f.agents.velocities[1], ped_vel, atol=1e-4)  # global -> ego frame
    np.testing.assert_allclose(f.agents.velocities[0], 0.0, atol=1e-6)
    assert f.agents.track_ids[0] == stable_track_id("inst_car")
    assert f.agents.future_valid.sum(1).tolist() == [3, 1]
    np.testing.assert_allclose(f.agents.future[0, :3], np.tile(car[:2], (3, 1)), atol=1e-4)
    ped_next = source.load_frame("scene-0001", 2).agents
    expected = transform_points(ped_next.boxes[1:2, :2], np.linalg.inv(fx.ego2global(0.5)) @ fx.ego2global(1.0))
    np.testing.assert_allclose(f.agents.future[1, 0], expected[0], atol=1e-4)


def test_ego_future_and_command(source):
    f = source.load_frame("scene-0001", 1)
    assert f.ego_future.valid.tolist() == [True] * 3 + [False] * 5
    np.testing.assert_allclose(f.ego_future.poses[:3, 0], [2.0, 4.0, 6.0], atol=1e-4)
    assert f.ego_future.path_valid.sum() == 6 and f.ego.command == Command.STRAIGHT


@pytest.mark.parametrize("y, cmd", [(2.5, Command.LEFT), (-2.5, Command.RIGHT), (1.0, Command.STRAIGHT)])
def test_command_rule_uses_the_pose_at_3s(y, cmd):
    poses = np.zeros((8, 3), np.float32)
    poses[:, 0] = np.arange(1, 9)
    poses[5, 1] = y  # 3 s ahead
    poses[7, 1] = -y * 10  # later poses are ignored
    fut = EgoFuture(poses, np.ones(8, bool), np.zeros((20, 2)), np.ones(20, bool), np.zeros(6), np.ones(6, bool))
    assert command_from_future(fut) == cmd


def test_vector_map_cropped_to_bev(source):
    m = source.load_frame("scene-0001", 1).map  # ego at road x = 2
    assert m.available and {MAP_CLASSES[k] for k in m.line_labels} == set(MAP_CLASSES)
    divider = m.lines[list(m.line_labels).index(MAP_CLASSES.index("lane_divider"))]
    np.testing.assert_allclose(sorted(divider[:, 0]), [-30, 30], atol=1e-4)
    np.testing.assert_allclose(divider[:, 1], 0.0, atol=1e-4)
    crossing = m.lines[list(m.line_labels).index(MAP_CLASSES.index("ped_crossing"))]
    np.testing.assert_allclose([crossing[:, 0].min(), crossing[:, 0].max()], [18, 22], atol=1e-4)
    assert len(m.polygons["drivable_area"]) == 1


def test_without_map_expansion_map_is_disabled(tmp_path, caplog):
    fx.write_nuscenes(tmp_path, with_map=False, with_images=False)
    src = NuScenesSource(str(tmp_path), version=fx.VERSION)
    with caplog.at_level(logging.WARNING):
        f = src.load_frame("scene-0002", 0, with_images=False)
    assert not f.map.available and "map task disabled" in caplog.text
    with pytest.raises(DataError, match=r"CAM_FRONT.*filename"):
        src.load_frame("scene-0002", 0, with_images=True)  # no JPEGs written
    with pytest.raises(DataError, match="version folder"):
        NuScenesSource(str(tmp_path), version="v1.0-trainval")


def test_detection_export_passes_the_official_eval(source, data, tmp_path):
    preds, poses = {}, {}
    for i in range(source.num_frames("scene-0002")):  # ground truth as predictions
        f = source.load_frame("scene-0002", i, with_images=False)
        poses[f.token] = f.ego.ego2global
        preds[f.token] = {
            "boxes": f.agents.boxes,
            "velocities": f.agents.velocities,
            "labels": f.agents.labels,
            "scores": np.ones(len(f.agents)),
            "track_ids": f.agents.track_ids,
        }
    write_nuscenes_results(tmp_path / "det.json", preds, poses)
    rec = json.loads((tmp_path / "det.json").read_text())["results"][f.token][0]
    ann = source.nusc.get("sample_annotation", source.nusc.get("sample", f.token)["anns"][0])
    np.testing.assert_allclose(rec["translation"], ann["translation"], atol=1e-4)
    np.testing.assert_allclose(rec["size"], ann["size"], atol=1e-5)
    assert abs(abs(np.dot(rec["rotation"], ann["rotation"])) - 1) < 1e-6
    summary = fx.devkit_detection(source.nusc, tmp_path / "det.json", tmp_path / "out")
    assert summary["mean_ap"] == pytest.approx(0.1)  # car AP 1, the nine absent classes 0
    assert rec["attribute_name"] == "vehicle.parked"  # the submission rule for a car standing still
    assert summary["label_tp_errors"]["car"]["attr_err"] == 0.0  # ... which the GT's attribute confirms
    trk = nuscenes_results(preds, poses, tracking=True)["results"][f.token][0]
    assert trk["tracking_name"] == "car" and trk["tracking_id"] == str(stable_track_id("inst_car_b"))
