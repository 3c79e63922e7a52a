"""Bench2Drive loader on a fixture clip in the official layout (gzip JSON annotations at 10 Hz, CARLA axes)."""

import gzip
import json
import logging
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures import b2d_fixture as fx
from united.data.bench2drive import Bench2DriveSource, carla_yaw
from united.data.geometry import project_points, wrap_angle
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


L = np.diag([1.0, -1.0, 1.0, 1.0])  # CARLA (left-handed) <-> ours


def ego2global(raw: int) -> np.ndarray:
    return L @ fx.ego_carla(raw) @ L


def local(raw: int, carla_matrix: np.ndarray) -> np.ndarray:
    """A CARLA actor transform in our ego frame of a raw frame."""
    return np.linalg.inv(ego2global(raw)) @ L @ carla_matrix @ L


def test_ego_pose_is_the_vehicle_origin_not_the_gnss(source):
    assert source.num_frames(fx.CLIP) == 9  # 41 frames at 10 Hz, every 5th
    f = source.load_frame(fx.CLIP, 2)  # raw frame 10, t = 1 s
    assert f.token == f"{fx.CLIP}/00010" and f.timestamp == pytest.approx(1.0)
    np.testing.assert_allclose(f.ego.ego2global, ego2global(10), atol=1e-9)
    # the anno x, y is the GNSS 1.4 m behind: a pose built from it would move every box 1.4 m against cam2ego
    gnss = fx.gnss_xy(10) * [1, -1]
    np.testing.assert_allclose(np.linalg.inv(f.ego.ego2global)[:2] @ [*gnss, fx.EGO0[2], 1], [fx.GNSS_X, 0], atol=1e-9)
    np.testing.assert_allclose(f.ego.velocity, [fx.SPEED, 0.0])
    np.testing.assert_allclose(f.ego.acceleration, [0.5, -0.2])  # CARLA y (right) -> our y (left)


def test_carla_yaw_convention():
    assert carla_yaw(90.0) == pytest.approx(-np.pi / 2)  # facing CARLA +y (right) -> clockwise quarter turn
    assert carla_yaw(-30.0) == pytest.approx(np.pi / 6)


def test_every_class_the_collector_writes(source):
    """Parked vehicles (no base_type) and the van are cars, cones and warning boards cones; the ego, lights,
    signs, debris and the car on the bridge above are not agents."""
    f = source.load_frame(fx.CLIP, 0)
    assert f.agents.track_ids.tolist() == list(fx.KEPT)
    assert [AGENT_CLASSES[i] for i in f.agents.labels] == list(fx.KEPT.values())
    parked = f.agents.boxes[1]
    np.testing.assert_allclose(parked, [15.0, -3.0, 0.7, 4.6, 2.0, 1.4, -np.pi / 2], atol=1e-5)  # from world2vehicle
    cone, board = f.agents.boxes[4], f.agents.boxes[5]
    np.testing.assert_allclose(cone, [12.0, -2.0, 0.4, 0.4, 0.4, 0.8, 0.0], atol=1e-5)
    np.testing.assert_allclose(board, [25.0, -2.5, 1.2, 1.8, 2.8, 2.4, np.pi / 2], atol=1e-5)  # from world2sign


def test_velocities_as_the_converter(source):
    f0, f1 = source.load_frame(fx.CLIP, 0), source.load_frame(fx.CLIP, 1)  # raw 0 and 5
    np.testing.assert_allclose(f0.agents.velocities[0], [fx.CAR_SPEED, 0.0], atol=1e-5)  # along its heading
    np.testing.assert_allclose(f0.agents.velocities[1:3], 0.0)
    np.testing.assert_allclose(f0.agents.velocities[3], 0.0)  # a walker on the first frame: no previous one
    walker = local(5, fx.walker_carla(5))  # 1 m/s (its 10 Hz displacement) along its heading
    np.testing.assert_allclose(f1.agents.velocities[3], walker[:2, 0], atol=1e-4)


def test_cameras_see_the_boxes_where_carla_does(source):
    """A box centre through our ego frame and cameras lands on CARLA's own world2cam pixel."""
    f = source.load_frame(fx.CLIP, 1)
    anno = fx.anno(5)
    uv, valid = project_points(f.agents.boxes[1:2, :3], f.cameras.ego2img)
    centre = np.r_[anno["bounding_boxes"][2]["center"], 1.0]
    assert anno["bounding_boxes"][2]["id"] == "300" and valid[0, 0]
    cam = np.asarray(anno["sensors"]["CAM_FRONT"]["world2cam"]) @ centre
    pix = np.asarray(anno["sensors"]["CAM_FRONT"]["intrinsic"]) @ np.array([cam[1], -cam[2], cam[0]])
    np.testing.assert_allclose(uv[0, 0], pix[:2] / pix[2], atol=1e-3)


def test_ego_targets_in_the_turn_and_commands(source):
    f = source.load_frame(fx.CLIP, 0)
    expected = np.stack([local(0, fx.ego_carla(5 * k)) for k in range(1, 9)])
    np.testing.assert_allclose(f.ego_future.poses[:, :2], expected[:, :2, 3], atol=1e-5)
    np.testing.assert_allclose(f.ego_future.poses[:, 2], np.arctan2(expected[:, 1, 0], expected[:, 0, 0]), atol=1e-6)
    assert f.ego_future.poses[-1, 2] == pytest.approx(-np.deg2rad(fx.YAW_RATE_DEG) * 4, abs=1e-6)  # 36 deg left
    np.testing.assert_allclose(f.ego_future.speed, fx.SPEED, atol=2e-3)  # chords of the arc
    assert f.ego_future.path_valid.sum() == 15  # 16 m of arc, 15.9 m of chords
    cmds = [source.load_frame(fx.CLIP, i, with_images=False).ego.command for i in range(5)]
    assert cmds == [Command.STRAIGHT, Command.STRAIGHT, Command.LEFT, Command.STRAIGHT, Command.RIGHT]
    end = source.load_frame(fx.CLIP, 6, with_images=False)  # 2 poses left
    assert end.ego_future.valid.sum() == 2


def test_agent_futures_in_the_current_frame(source):
    f = source.load_frame(fx.CLIP, 0)
    np.testing.assert_allclose(f.agents.future[1, :8], np.tile([15.0, -3.0], (8, 1)), atol=1e-5)  # parked
    car = np.stack([local(0, fx.car_carla(5 * k))[:2, 3] for k in range(1, 9)])
    np.testing.assert_allclose(f.agents.future[0, :8], car, atol=1e-5)
    assert f.agents.future_valid.sum(1).tolist() == [8] * 6  # 8 later 2 Hz frames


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
    with pytest.raises(DataError, match=r"00005\.json\.gz: missing field 'speed'"):
        Bench2DriveSource(str(bad)).scenes("all")


def _rewrite(folder, raw: int, anno: dict) -> None:
    with gzip.open(folder / "anno" / f"{raw:05d}.json.gz", "wt") as f:
        json.dump(anno, f)


@pytest.mark.parametrize(
    "box,change,message",
    [
        (1, {"base_type": "tank"}, r"box id 217 .*'tank'"),
        (2, {"type_id": "/Game/Carla/Static/Static/SM_Bench.SM_Bench"}, r"box id 300 .*SM_Bench"),
        (7, {"type_id": "static.prop.bench01"}, r"box id 400 .*'traffic_sign'.*bench01"),
        (0, {"world2ego": None}, r"ego_vehicle box has no field 'world2ego'"),
    ],
)
def test_unknown_classes_and_missing_pose_are_named(tmp_path, box, change, message):
    folder = fx.write_clip(tmp_path, n_raw=20, images=False)
    a = fx.anno(10)
    a["bounding_boxes"][box].update(change)
    a["bounding_boxes"][box] = {k: v for k, v in a["bounding_boxes"][box].items() if v is not None}
    _rewrite(folder, 10, a)
    with pytest.raises(DataError, match=r"00010\.json\.gz.*" + message):
        Bench2DriveSource(str(tmp_path)).scenes("all")


def test_missing_camera(tmp_path):
    fx.write_clip(tmp_path, n_raw=20, images=False)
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


# ------------------------------------------------------------------ golden: Bench2DriveZoo's converter on the fixture
GOLDEN = Path(__file__).parents[1] / "fixtures" / "golden" / "bench2drive" / "zoo_prepare.json"
ZOO_CLASS = {"car": "car", "van": "car", "pedestrian": "pedestrian", "traffic_cone": "traffic_cone"}


def _lidar_to_ego(lidar2ego: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(..., 2) LiDAR-frame xy -> ego xy; exact for a LiDAR mounted level (no z in its xy rows)."""
    assert np.allclose(lidar2ego[:2, 2], 0)
    return xy @ lidar2ego[:2, :2].T + lidar2ego[:2, 3]


@pytest.mark.parametrize("index", range(9))
def test_equals_the_zoo_converter(source, index):
    """prepare_B2D.py / B2D_e2e_dataset.py outputs (make_golden.py beside the JSON), moved from the Zoo's LiDAR
    frame (x right, y forward, box yaw -yaw - pi/2) into our vehicle frame."""
    zoo = json.loads(GOLDEN.read_text())["frames"][str(5 * index)]
    f = source.load_frame(fx.CLIP, index, with_images=False)
    e = np.asarray(zoo["lidar2ego"])
    np.testing.assert_allclose(f.ego.ego2global, np.linalg.inv(zoo["world2ego"]), atol=1e-3)

    keep = [k for k, n in enumerate(zoo["gt_names"]) if n in ZOO_CLASS]
    assert f.agents.track_ids.tolist() == [zoo["gt_ids"][k] for k in keep]
    assert [AGENT_CLASSES[c] for c in f.agents.labels] == [ZOO_CLASS[zoo["gt_names"][k]] for k in keep]
    boxes = np.asarray(zoo["gt_boxes"])[keep]
    np.testing.assert_allclose(f.agents.boxes[:, :3], (boxes[:, :3] @ e[:3, :3].T + e[:3, 3]), atol=1e-3)
    np.testing.assert_allclose(f.agents.boxes[:, 3:6], boxes[:, [4, 3, 5]], atol=1e-3)  # w, l, h -> l, w, h
    np.testing.assert_allclose(wrap_angle(f.agents.boxes[:, 6] - (-boxes[:, 6] - np.pi)), 0, atol=1e-3)
    np.testing.assert_allclose(f.agents.velocities, boxes[:, 7:9] @ e[:2, :2].T, atol=1e-3)

    fut, fut_mask = np.asarray(zoo["future"])[keep], np.asarray(zoo["future_mask"], bool)[keep]
    assert (f.agents.future_valid == fut_mask).all()
    np.testing.assert_allclose(f.agents.future[fut_mask], _lidar_to_ego(e, fut[fut_mask]), atol=1e-3)

    # the Zoo plans the LiDAR origin; ours is the vehicle origin: shift by the mount, rotated by each future yaw
    plan, valid = np.asarray(zoo["ego_future"]), np.asarray(zoo["ego_future_mask"], bool)
    yaw = wrap_angle(-(plan[:, 2] + np.pi))
    mount = np.stack([np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)], 1).reshape(-1, 2, 2) @ e[:2, 3]
    assert (f.ego_future.valid[:6] == valid).all()
    np.testing.assert_allclose(
        f.ego_future.poses[:6][valid, :2], (_lidar_to_ego(e, plan[:, :2]) - mount)[valid], atol=1e-3
    )
    np.testing.assert_allclose(wrap_angle(f.ego_future.poses[:6, 2] - yaw)[valid], 0, atol=1e-3)
