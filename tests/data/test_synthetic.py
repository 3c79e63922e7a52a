import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from united.data.geometry import box_polygon_xy, pose_matrix, project_points, relative_pose, transform_points
from united.data.schema import Clip, SchemaError
from united.data.synthetic import EgoControl, SyntheticSource, World, rig_cameras, simulate
from united.data.synthetic.__main__ import main
from united.data.synthetic.groundtruth import Ranges, SceneGroundTruth
from united.data.synthetic.render import CLASS_COLOURS, SceneRenderer, clip_near
from united.data.synthetic.show import show_frame
from united.data.synthetic.storage import _write_npz, make_splits, scene_seeds
from united.data.synthetic.world import Snapshot
from united.metrics.pdm import PDMScenario

TINY = ["--scenes", "3", "--frames", "4", "--image-size", "16", "32"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "a"
    main(["--out", str(root), "--seed", "3", *TINY])
    return root


@pytest.fixture(scope="module")
def scene():
    world = World(5)
    snaps = simulate(world, 14)
    gt = SceneGroundTruth(world, snaps, "s", Ranges())
    cams = rig_cameras("nuscenes6", (16, 32))
    return world, snaps, [gt.frame(i, cams).validate() for i in range(len(snaps))]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_front_camera_projection_of_point_and_box_keypoint():
    cams = rig_cameras("navsim8", (96, 192))
    cam_pos = cams.cam2ego[0, :3, 3]
    ahead = np.array(
        [
            [cam_pos[0] + 10.0, cam_pos[1], cam_pos[2]],
            [cam_pos[0] + 10.0, cam_pos[1] + 1.0, cam_pos[2]],
            [cam_pos[0] - 3.0, 0.0, cam_pos[2]],
        ]
    )
    uv, valid = project_points(ahead, cams.ego2img)
    f = cams.intrinsics[0, 0, 0]
    np.testing.assert_allclose(uv[0, 0], [96.0, 48.0], atol=1e-3)  # principal point
    np.testing.assert_allclose(uv[0, 1], [96.0 - f / 10.0, 48.0], atol=1e-3)  # +y (left) moves left in the image
    assert valid[0].tolist() == [True, True, False]  # behind the front camera: dropped
    top_centre = np.array([[cam_pos[0] + 20.0, cam_pos[1], cam_pos[2] + 2.0]])  # a box keypoint 2 m above the axis
    uv, _ = project_points(top_centre, cams.ego2img)
    np.testing.assert_allclose(uv[0, 0], [96.0, 48.0 - f * 2.0 / 20.0], atol=1e-3)


def test_unknown_rig_is_rejected():
    with pytest.raises(ValueError, match="unknown camera rig 'foo'"):
        rig_cameras("foo", (16, 32))


def test_cli_is_deterministic_per_seed(dataset, tmp_path):
    main(["--out", str(tmp_path / "b"), "--seed", "3", *TINY])
    main(["--out", str(tmp_path / "c"), "--seed", "4", *TINY])
    same, other = _files(dataset), _files(tmp_path / "b")
    assert same.keys() == other.keys() and same == other
    assert _files(tmp_path / "c")["scenes/scene_00000/scene.npz"] != same["scenes/scene_00000/scene.npz"]
    meta = json.loads((dataset / "meta.json").read_text())
    assert meta["rig"] == "nuscenes6" and meta["frames"] == 4 and meta["image_size"] == [16, 32]


def test_splits_are_disjoint_and_cover_all_scenes(dataset):
    for n in (3, 10, 48):
        splits = make_splits(n, 0)
        names = [s for v in splits.values() for s in v]
        assert len(names) == len(set(names)) == n and all(splits.values())
    splits = json.loads((dataset / "splits.json").read_text())
    assert sorted(s for v in splits.values() for s in v) == [f"scene_0000{i}" for i in range(3)]


def test_agent_and_ego_futures_match_later_frames(scene):
    _, _, frames = scene
    checked = 0
    for i, f in enumerate(frames):
        for a, tid in enumerate(f.agents.track_ids):
            for k in np.flatnonzero(f.agents.future_valid[a]):
                later = frames[i + k + 1]
                hit = np.flatnonzero(later.agents.track_ids == tid)
                if len(hit):
                    moved = transform_points(
                        later.agents.boxes[hit, :2], relative_pose(later.ego.ego2global, f.ego.ego2global)
                    )
                    np.testing.assert_allclose(f.agents.future[a, k], moved[0], atol=1e-3)
                    checked += 1
        for k in np.flatnonzero(f.ego_future.valid):
            origin = transform_points(
                np.zeros((1, 2)), relative_pose(frames[i + k + 1].ego.ego2global, f.ego.ego2global)
            )
            np.testing.assert_allclose(f.ego_future.poses[k, :2], origin[0], atol=1e-3)
    assert checked > 50
    assert not frames[-1].ego_future.valid.any() and frames[0].ego_future.valid.all()


def test_everything_is_cropped_to_its_range(scene):
    _, _, frames = scene
    r = Ranges()
    for f in frames:
        pts = np.concatenate(f.map.lines)
        assert (pts[:, 0] >= r.map[0] - 1e-3).all() and (pts[:, 0] <= r.map[1] + 1e-3).all()
        assert (np.abs(pts[:, 1]) <= r.map[3] + 1e-3).all()
        assert (np.abs(f.agents.boxes[:, :2]) <= r.agents[1]).all()
        polys = np.concatenate(
            [p for v in f.map.polygons.values() for p in v] + [f.map.route[:, :2]] + f.map.centerlines
        )
        assert (np.abs(polys) <= r.planning[1] + 1e-3).all()
    assert sum(len(f.map.polygons["drivable_area"]) for f in frames) > 0


def test_expert_never_collides(scene):
    _, snaps, _ = scene
    for snap in snaps:
        ego = Polygon(box_polygon_xy(_ego_box(snap)[None])[0])
        for box in snap.boxes:
            assert not ego.intersects(Polygon(box_polygon_xy(box[None])[0]))


def _ego_box(snap: Snapshot) -> np.ndarray:
    x, y, yaw = snap.ego_pose
    return np.array([x + 1.461 * np.cos(yaw), y + 1.461 * np.sin(yaw), 0.9, 5.176, 2.297, 1.777, yaw])


def test_external_ego_commands():
    world = World(1)
    start = world.ego_pose.copy()
    straight = np.stack([np.arange(1, 9) * 5.0, np.zeros(8), np.zeros(8)], 1)  # 10 m/s straight ahead
    world.step(straight)
    moved = transform_points(world.ego_pose[None, :2], np.linalg.inv(pose_matrix(*start)))[0]
    np.testing.assert_allclose(moved, [1.0, 0.0], atol=1e-6)
    v, before = world.ego_v, world.ego_pose.copy()
    world.step(EgoControl(acceleration=2.0, steering=0.0))
    assert np.linalg.norm(world.ego_pose[:2] - before[:2]) == pytest.approx(v * 0.1, abs=1e-6)  # old speed moves
    assert world.ego_v == pytest.approx(v + 0.2, abs=1e-6)  # ...and the acceleration applies from the next step
    with pytest.raises(ValueError, match="ego_command"):
        world.step(np.zeros((8, 2)))


def _render(boxes: np.ndarray, labels: np.ndarray) -> np.ndarray:
    world = World(2)
    cams = rig_cameras("nuscenes6", (48, 96))
    snap = Snapshot(
        0.0,
        np.array([1e4, 1e4, 0.0]),
        np.zeros(2),
        np.zeros(2),
        0.0,
        np.arange(len(boxes)),
        labels,
        boxes,
        np.zeros((len(boxes), 2)),
        np.zeros(0, np.int64),
    )
    return SceneRenderer(world.network, cams).render(snap)  # far from every road: plain sky and ground


def test_renderer_depth_order_and_nothing_behind_camera():
    near = np.array([1e4 + 12.0, 1e4, 1.0, 2.0, 2.0, 2.0, 0.0])
    far = np.array([1e4 + 25.0, 1e4, 2.0, 4.0, 4.0, 4.0, 0.0])
    for order in ([near, far], [far, near]):  # input order must not matter
        img = _render(np.stack(order), np.array([0, 1]) if order[0] is near else np.array([1, 0]))[0]
        centre = img[24, 48].astype(float)
        car, truck = CLASS_COLOURS[0], CLASS_COLOURS[1]
        assert np.argmax(centre) == np.argmax(car) and np.argmax(centre) != np.argmax(truck)
    empty = _render(np.zeros((0, 7)), np.zeros(0, np.int64))
    behind = _render(np.array([[1e4 - 6.0, 1e4, 1.0, 4.0, 2.0, 2.0, 0.0]]), np.array([0]))
    assert (behind[0] == empty[0]).all()  # behind the front camera: nothing drawn in it
    assert (behind[5] != empty[5]).any()  # ...but the back camera sees it


def test_clip_near_keeps_only_front_part():
    quad = np.array([[-1.0, 0, -2], [1.0, 0, -2], [1.0, 0, 4], [-1.0, 0, 4]])
    out = clip_near(quad, 0.5)
    assert (out[:, 2] >= 0.5 - 1e-9).all() and len(out) == 4
    assert len(clip_near(quad - [0, 0, 10], 0.5)) == 0


def test_source_loads_valid_frames_and_show_writes_png(dataset, tmp_path):
    src = SyntheticSource(dataset)
    scene = src.scenes("train")[0]
    f = src.load_frame(scene, 1)
    assert f.cameras.images.shape == (6, 16, 32, 3) and f.cameras.images.dtype == np.uint8
    assert src.load_frame(scene, 1, with_images=False).cameras.images is None
    out = show_frame(str(dataset), str(tmp_path / "frame.png"), scene, 1)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_error_messages(dataset, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nowhere.*python -m united.data.synthetic"):
        SyntheticSource(tmp_path / "nowhere")
    with pytest.raises(SchemaError, match="rig 'navsim8' expects 8"):
        SyntheticSource(dataset, rig="navsim8")
    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    scene = root / "scenes" / "scene_00000"
    (scene / "images" / "001_CAM_BACK.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(SchemaError, match="001_CAM_BACK.jpg"):
        SyntheticSource(root).load_frame("scene_00000", 1)
    (scene / "images" / "002_CAM_FRONT.jpg").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="002_CAM_FRONT.jpg"):
        SyntheticSource(root)
    src = SyntheticSource(root, skip_bad_frames=True)
    assert src.skipped == 1 and src.num_frames("scene_00000") == 3
    with np.load(scene / "scene.npz") as npz:
        arrays = {k[:-4] if k.endswith(".npy") else k: npz[k] for k in npz.files}
    arrays["000/ego2global"] = np.full((4, 4), np.nan)
    _write_npz(scene / "scene.npz", arrays)
    with pytest.raises(SchemaError, match="ego.ego2global.*NaN"):
        src.load_frame("scene_00000", 0)


# NAVSIM comfort bounds (nuPlan ego_is_comfortable): decel, jerk, lateral acceleration, yaw rate, yaw acceleration.
COMFORT = {"decel": 4.05, "jerk": 4.13, "lat": 4.89, "yaw_rate": 0.95, "yaw_accel": 1.93}


def _comfort_stats(poses: np.ndarray, dt: float = 0.1) -> dict[str, float]:
    """Peak comfort quantities of a (T, 3) pose log, by finite differences of the poses alone."""
    v = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) / dt
    accel = np.diff(v) / dt
    yaw_rate = np.diff(np.unwrap(poses[:, 2])) / dt
    return {
        "decel": float(-accel.min()),
        "jerk": float(np.abs(np.diff(accel) / dt).max()),
        "lat": float(np.abs(v * yaw_rate).max()),
        "yaw_rate": float(np.abs(yaw_rate).max()),
        "yaw_accel": float(np.abs(np.diff(yaw_rate) / dt).max()),
    }


def test_expert_is_comfortable_at_10hz():
    # seeds that brake for red lights, stopped traffic and junction turns (hard braking before the fix)
    peaks = []
    for seed in (0, 4, 5, 6, 12, 15):
        world = World(seed)
        for _ in range(20):  # the warm-up that simulate() does not log
            world.step()
        log = [world.ego_pose.copy()]
        for _ in range(95):
            world.step()
            log.append(world.ego_pose.copy())
        peaks.append(_comfort_stats(np.stack(log)))
    worst = {k: max(p[k] for p in peaks) for k in COMFORT}
    assert all(worst[k] <= bound for k, bound in COMFORT.items()), worst
    assert worst["decel"] > 1.0 and worst["lat"] > 1.0  # the seeds do brake and turn


def test_generator_keeps_the_same_world_and_refuses_another_without_overwrite(dataset, tmp_path, capsys):
    root = tmp_path / "w"
    shutil.copytree(dataset, root)
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*")}
    main(["--out", str(root), "--seed", "3", *TINY])  # the same settings: kept as it is, nothing rewritten
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*")} == stamps
    before = _files(root)
    for other in (["--seed", "4"], ["--seed", "3", "--noise"]):  # another seed, another render setting
        with pytest.raises(SystemExit):
            main(["--out", str(root), *other, *TINY])
        assert "made with other settings" in capsys.readouterr().err and _files(root) == before
    meta = json.loads((root / "meta.json").read_text())
    (root / "meta.json").write_text(json.dumps({**meta, "version": meta["version"] - 1}))
    with pytest.raises(SystemExit):  # a world of an older generator
        main(["--out", str(root), "--seed", "3", *TINY])
    assert "'version'" in capsys.readouterr().err
    main(["--out", str(root), "--seed", "4", "--overwrite", *TINY])
    assert json.loads((root / "meta.json").read_text())["seed"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w"]  # no temporary directory left beside it
    main(["--out", str(tmp_path / "fresh"), "--seed", "4", *TINY])
    assert _files(root) == _files(tmp_path / "fresh")  # replaced by the whole world, nothing of the old one


def test_overwrite_never_deletes_what_is_not_a_world(tmp_path, capsys):
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(SystemExit):
        main(["--out", str(other), "--overwrite", *TINY])
    assert "notes.txt" in capsys.readouterr().err and sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    (tmp_path / "empty").mkdir()
    main(["--out", str(tmp_path / "empty"), *TINY])  # an empty directory is fine
    assert (tmp_path / "empty" / "meta.json").is_file()


def test_roadblocks_group_lanes_as_nuplan_lane_groups_and_roads_have_speed_limits():
    limits = set()
    for seed in range(4):
        net = World(seed).network
        blocks = [{net.lanes[i].roadblock for i in ids} for r in net.roads for ids in (r.forward, r.backward)]
        assert all(len(b) == 1 for b in blocks)  # one road, one direction: one roadblock
        road_blocks = [b.pop() for b in blocks]
        assert len(set(road_blocks)) == len(road_blocks)  # ...of its own
        for r in net.roads:
            assert r.speed_limit in net.config.speed_limits
            assert all(net.lanes[i].speed_limit == r.speed_limit for i in r.forward + r.backward)
        movements: dict[tuple, set] = {}
        for lane in net.lanes.values():
            if lane.connector:  # one roadblock connector per movement, none shared with a road
                src = next(i for i in net.lanes if lane.id in net.lanes[i].successors)
                dst = lane.successors[0]
                movements.setdefault((net.lanes[src].roadblock, net.lanes[dst].roadblock), set()).add(lane.roadblock)
                assert lane.roadblock not in road_blocks
                assert lane.speed_limit == min(net.lanes[src].speed_limit, net.lanes[dst].speed_limit)
        assert movements and all(len(b) == 1 for b in movements.values())
        assert len({b for v in movements.values() for b in v}) == len(movements)
        limits |= {r.speed_limit for r in net.roads}
    assert len(limits) > 1  # drawn per road


def test_traffic_and_expert_keep_to_the_speed_limits():
    over, ego_share = [], []
    for seed in (0, 1, 2):
        world = World(seed)
        fleet = world.fleet
        for _ in range(150):
            world.step()
            limit = np.array([p.v_limit[min(int(s), len(p.v_limit) - 1)] for p, s in zip(fleet.paths, fleet.s)])
            over.append(float((fleet.v / limit).max()))
            ego_share.append(fleet.v[0] / limit[0])
    assert max(over) <= 1.02  # agents and ego within the limit of the lane they are on
    assert max(ego_share) > 0.9  # ...and the expert drives up to it where the road is free


def test_stored_frames_carry_roadblocks_speed_limits_route_roadblocks_and_polygon_ids(dataset):
    src = SyntheticSource(dataset)
    scene = src.scenes("train")[0]
    world = World(scene_seeds(3, int(scene.split("_")[1]))[0])
    gt = SceneGroundTruth(world, simulate(world, 4), scene, Ranges())
    lanes = world.network.lanes
    for i in range(src.num_frames(scene)):
        stored, made = (
            src.load_frame(scene, i, with_images=False).map,
            gt.frame(i, rig_cameras("nuscenes6", (16, 32))).map,
        )
        assert (
            len(stored.centerline_roadblock_ids) == len(stored.centerline_speed_limits) == len(stored.centerlines) > 0
        )
        for key in (
            "centerline_ids",
            "centerline_roadblock_ids",
            "centerline_speed_limits",
            "route_roadblock_ids",
            "route_lane_ids",
        ):
            np.testing.assert_array_equal(getattr(stored, key), getattr(made, key))
        assert stored.polygon_ids.keys() == made.polygon_ids.keys() == {"lane", "lane_connector", "red_light"}
        line_of = dict(zip(stored.centerline_ids.tolist(), stored.centerlines))
        for layer, ids in stored.polygon_ids.items():  # a lane surface carries its centerline's id
            np.testing.assert_array_equal(ids, made.polygon_ids[layer])
            assert len(ids) == len(stored.polygons[layer]) and set(ids.tolist()) <= set(line_of)
            for k in set(ids.tolist()):  # the parts of its surface hold its centerline
                surface = unary_union([Polygon(q) for q, j in zip(stored.polygons[layer], ids) if j == k])
                assert surface.buffer(1e-3).contains(LineString(line_of[k]).interpolate(0.5, normalized=True))
        assert stored.route_roadblock_ids.tolist() == list(
            dict.fromkeys(lanes[i].roadblock for i in world.network.route)
        )
        on_route = set(stored.route_roadblock_ids.tolist())
        assert set(stored.route_lane_ids.tolist()) == {
            i for i in stored.centerline_ids.tolist() if lanes[i].roadblock in on_route
        }


def _clip_on_a_multilane_road(seed: int) -> tuple[World, Clip, int]:
    """A clip whose current ego lane is a road lane (not a junction connector) of a road with >= 2 lanes a side,
    and the index of that lane on its road (0 = inner)."""
    world = World(seed)
    snaps = simulate(world, 20)
    gt = SceneGroundTruth(world, snaps, "s", Ranges())
    net, cams = world.network, rig_cameras("nuscenes6", (16, 32))
    assert net.lanes_per_direction >= 2
    starts = np.cumsum([0.0] + [net.lanes[i].length for i in net.route])
    for k in range(3, 12):
        lane = net.route[int(np.searchsorted(starts, snaps[k].ego_route_s, side="right")) - 1]
        road = next((r for r in net.roads if lane in r.forward), None)
        if road is not None:
            frames = [gt.frame(i, cams) for i in range(k - 3, k + 9)]
            return world, Clip(frames[:3], frames[3], frames[4:]), lane
    raise AssertionError(f"seed {seed}: the ego is in junctions throughout")


def test_pdm_scenario_of_a_synthetic_clip_has_the_speed_limit_and_route_lanes_by_roadblock():
    for seed in (1, 3):
        world, clip, lane = _clip_on_a_multilane_road(seed)
        net = world.network
        road = next(r for r in net.roads if lane in r.forward)
        e, w = road.forward.index(lane), net.lane_width
        scenario = PDMScenario.from_clip(clip)
        assert scenario.speed_limit == pytest.approx(net.lanes[lane].speed_limit, abs=1e-4)
        route = unary_union([Polygon(p) for p in scenario.route_lanes])
        neighbour = Point(0.0, w if e > 0 else -w)  # the next lane in the ego's direction (inner lanes are left)
        oncoming = Point(0.0, (e + 1) * w)  # the first lane beyond the centre line
        assert route.contains(Point(0.0, 0.0)) and route.contains(neighbour) and not route.contains(oncoming)
        lanes = unary_union([Polygon(p) for p in clip.current.map.polygons["lane"]])
        assert lanes.contains(oncoming)
