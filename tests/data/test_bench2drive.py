"""Bench2Drive loader on a fixture clip in the official layout (gzip JSON annotations at 10 Hz, CARLA axes)."""

import gzip
import logging

import numpy as np
import pytest

from tests.fixtures import b2d_fixture as fx
from united.data.bench2drive import Bench2DriveSource, carla_yaw
from united.data.geometry import pose_matrix, project_points
from united.data.schema import AGENT_CLASSES, MAP_CLASSES, Command
from united.data.sources import DataError


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("b2d")
    fx.write_clip(root)
    fx.write_town_map(root)
    return root


@pytest.fixture(scope="module")
def source(root):
    src = Bench2DriveSource(str(root), maps_root=str(root / "maps"))
    assert src.scenes("all") == [fx.CLIP]
    return src


def test_sampling_and_ego_pose(source):
    assert source.num_frames(fx.CLIP) == 9  # 41 frames at 10 Hz, every 5th
    f = source.load_frame(fx.CLIP, 2)  # raw frame 10, t = 1 s
    assert f.token == f"{fx.CLIP}/00010" and f.timestamp == pytest.approx(1.0)
    yaw = np.deg2rad(-fx.EGO_YAW_DEG)
    p = fx.EGO0 + fx.SPEED * 1.0 * np.array([np.cos(-yaw), np.sin(-yaw), 0.0])  # CARLA position at t = 1 s
    np.testing.assert_allclose(f.ego.ego2global, pose_matrix(p[0], -p[1], yaw, fx.EGO0[2]), atol=1e-9)
    np.testing.assert_allclose(f.ego.velocity, [fx.SPEED, 0.0])
    np.testing.assert_allclose(f.ego.acceleration, [0.5, -0.2])  # CARLA y (right) -> our y (left)


def test_carla_yaw_convention():
    assert carla_yaw(90.0) == pytest.approx(-np.pi / 2)  # facing CARLA +y (right) -> clockwise quarter turn
    assert carla_yaw(-30.0) == pytest.approx(np.pi / 6)


def test_boxes_yaw_sizes_velocities(source):
    f = source.load_frame(fx.CLIP, 0)
    assert [AGENT_CLASSES[i] for i in f.agents.labels] == ["car", "pedestrian"]  # no ego, no traffic light
    car, walker = f.agents.boxes
    np.testing.assert_allclose(car, [15.0, -3.0, 0.7, 4.6, 2.0, 1.4, -np.pi / 2], atol=1e-5)  # from world2vehicle
    np.testing.assert_allclose(walker[:2], [8.0, 4.0], atol=1e-5)
    assert walker[6] == pytest.approx(-np.pi / 2 + np.deg2rad(fx.EGO_YAW_DEG), abs=1e-5)  # CARLA yaw 90 relative
    a = np.deg2rad(fx.EGO_YAW_DEG)  # walker: 1 m/s along global -y, seen from an ego at yaw -30 degrees
    np.testing.assert_allclose(f.agents.velocities[1], [np.sin(a), -np.cos(a)], atol=1e-4)
    np.testing.assert_allclose(f.agents.velocities[0], 0.0)
    assert f.agents.track_ids.tolist() == [217, 305]
    np.testing.assert_allclose(f.agents.future[0, :8], np.tile([15.0, -3.0], (8, 1)), atol=1e-5)
    assert f.agents.future_valid.sum(1).tolist() == [8, 8]  # 8 later 2 Hz frames


def test_ego_targets_and_commands(source):
    f = source.load_frame(fx.CLIP, 0)
    np.testing.assert_allclose(f.ego_future.poses[:, 0], 2.0 * np.arange(1, 9), atol=1e-5)
    np.testing.assert_allclose(f.ego_future.speed, fx.SPEED, atol=1e-5)
    np.testing.assert_allclose(f.ego_future.path[:16, 0], np.arange(1, 17), atol=1e-5)  # 16 m left in the clip
    assert f.ego_future.path_valid.tolist() == [True] * 16 + [False] * 4
    cmds = [source.load_frame(fx.CLIP, i, with_images=False).ego.command for i in range(5)]
    assert cmds == [Command.STRAIGHT, Command.STRAIGHT, Command.LEFT, Command.STRAIGHT, Command.RIGHT]
    end = source.load_frame(fx.CLIP, 6, with_images=False)  # 2 poses left, 4 m driven
    assert end.ego_future.valid.sum() == 2 and end.ego_future.path_valid.sum() == 4


def test_cameras_project_like_carla(source):
    f = source.load_frame(fx.CLIP, 0)
    assert f.cameras.image_size == (fx.IMAGE_WH[1], fx.IMAGE_WH[0])
    np.testing.assert_allclose(f.cameras.images[:, 3, 3, 0], [40 * (k + 1) for k in range(6)], atol=2)  # JPEG q20
    # a point 10 m along the FRONT_LEFT camera axis (CARLA yaw -55 = 55 degrees to our left)
    a = np.deg2rad(55.0)
    point = np.array([[0.27 + 10 * np.cos(a), 0.55 + 10 * np.sin(a), 1.6]])
    uv, valid = project_points(point, f.cameras.ego2img)
    np.testing.assert_allclose(uv[1, 0], [fx.IMAGE_WH[0] / 2, fx.IMAGE_WH[1] / 2], atol=1e-3)
    assert valid[1, 0] and not valid[3, 0]
    # the same point through CARLA's own recipe: world2cam, then (x, y, z) -> (y, -z, x), then K
    anno = fx.anno(0)
    ego_c = fx.ego_carla(0)
    p_carla = ego_c @ np.r_[point[0, 0], -point[0, 1], point[0, 2], 1.0]
    cam = np.asarray(anno["sensors"]["CAM_FRONT_LEFT"]["world2cam"]) @ p_carla
    pix = np.asarray(anno["sensors"]["CAM_FRONT_LEFT"]["intrinsic"]) @ np.array([cam[1], -cam[2], cam[0]])
    np.testing.assert_allclose(pix[:2] / pix[2], uv[1, 0], atol=1e-3)


def test_town_map_and_missing_map(source, root, caplog):
    m = source.load_frame(fx.CLIP, 0, with_images=False).map
    assert {MAP_CLASSES[k] for k in m.line_labels} == set(MAP_CLASSES)
    divider = m.lines[list(m.line_labels).index(0)]
    np.testing.assert_allclose(divider[:, 1], -2.0, atol=1e-5)  # CARLA right -> our -y
    with caplog.at_level(logging.WARNING):
        bare = Bench2DriveSource(str(root))
        bare.scenes("all")
        assert not bare.load_frame(fx.CLIP, 0, with_images=False).map.available
    assert "map task disabled" in caplog.text


def test_splits_file(root, tmp_path):
    (tmp_path / "split.json").write_text(f'{{"train": ["v1/{fx.CLIP}"], "val": []}}')
    src = Bench2DriveSource(str(root), split_file=str(tmp_path / "split.json"))
    assert src.scenes("train") == [fx.CLIP] and src.scenes("val") == []
    with pytest.raises(DataError, match="split_file"):
        Bench2DriveSource(str(root)).scenes("train")


def test_bad_inputs(tmp_path):
    short = "ParkingExit_Town12_Route1_Weather0"
    fx.write_clip(tmp_path, n_raw=12, clip=short, images=False)  # 3 frames at 2 Hz < 4
    with pytest.raises(DataError, match=rf"{short}.*shorter than the history window"):
        Bench2DriveSource(str(tmp_path)).scenes("all")
    skip = Bench2DriveSource(str(tmp_path), skip_bad_frames=True)
    assert skip.scenes("all") == [] and skip.skips.count == 1

    bad = tmp_path / "b"
    folder = fx.write_clip(bad, n_raw=20, images=False)
    (folder / "anno" / "00005.json.gz").write_bytes(gzip.compress(b'{"x": 1')[:-6])
    with pytest.raises(DataError, match=r"00005\.json\.gz.*gzip JSON"):
        Bench2DriveSource(str(bad)).scenes("all")
    with gzip.open(folder / "anno" / "00005.json.gz", "wt") as f:
        f.write('{"x": 1.0}')
    with pytest.raises(DataError, match=r"00005\.json\.gz: missing field 'y'"):
        Bench2DriveSource(str(bad)).scenes("all")


def test_unknown_class_and_missing_camera(tmp_path):
    import json
    folder = fx.write_clip(tmp_path, n_raw=20, images=False)
    a = fx.anno(10)
    a["bounding_boxes"][1]["base_type"] = "tank"
    with gzip.open(folder / "anno" / "00010.json.gz", "wt") as f:
        json.dump(a, f)
    with pytest.raises(DataError, match=r"00010\.json\.gz: box id 217 .*'tank'"):
        Bench2DriveSource(str(tmp_path)).scenes("all")
    a["bounding_boxes"][1]["base_type"] = "car"
    with gzip.open(folder / "anno" / "00010.json.gz", "wt") as f:
        json.dump(a, f)
    src = Bench2DriveSource(str(tmp_path))
    src.scenes("all")
    with pytest.raises(DataError, match=r"rgb_front.*00000\.jpg"):
        src.load_frame(fx.CLIP, 0)


def test_crossings_cut_by_the_bev_range_stay_closed_rings():
    from united.data.sources import crop_lines
    ring = np.array([[25.0, -2], [35, -2], [35, 2], [25, 2], [25, -2]])  # crosses x_max = 30
    line = np.array([[0.0, -20.0], [0.0, 20.0]])
    lines, labels = crop_lines([ring, line], [MAP_CLASSES.index("ped_crossing"), 0], np.eye(4), (-30, 30, -15, 15))
    assert labels.tolist() == [MAP_CLASSES.index("ped_crossing"), 0]
    np.testing.assert_allclose(lines[0][0], lines[0][-1])  # closed
    np.testing.assert_allclose([lines[0][:, 0].min(), lines[0][:, 0].max()], [25, 30])
    np.testing.assert_allclose(sorted(lines[1][:, 1]), [-15, 15])  # the line is cut at y = +-15
