"""NAVSIM loader on a fixture log written in the official layouts (OpenScene pickle + JPEGs + nuPlan map.gpkg).

Golden values (tests/fixtures/golden/navsim/golden.json) were computed by nuplan-devkit's map API and navsim's
conversion functions on the same fixture (tests/fixtures/golden/navsim/make_golden.py says how); regenerate them
when the fixture changes."""

import json
import logging
import pickle
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.fixtures import navsim_fixture as fx
from united.data.clips import ClipDataset
from united.data.geometry import project_points
from united.data.navsim import NUM_FUTURE, NUM_HISTORY, NavsimSource
from united.data.nuplan_map import LAYERS, GeoPackage, NuplanMap, parse_gpkg_geometry
from united.data.schema import AGENT_CLASSES, MAP_CLASSES, Command
from united.data.sources import DataError, load_pickle, stable_track_id

GOLDEN = json.loads((Path(__file__).parents[1] / "fixtures/golden/navsim/golden.json").read_text())
TOL = 1e-3


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return fx.write_navsim(tmp_path_factory.mktemp("navsim"))


@pytest.fixture(scope="module")
def source(data):
    return NavsimSource(str(data["root"]), split_logs={"train": "mini"}, maps_root=str(data["maps"]))


@pytest.fixture(scope="module")
def scenes(source):
    return source.scenes("train")


def official_tokens(frames):
    """NAVSIM filter_scenes, written independently: windows of 14 at interval 1, route at frame 3."""
    out = []
    for s in range(0, len(frames), 1):
        window = frames[s : s + 14]
        if len(window) == 14 and window[3]["roadblock_ids"]:
            out.append(window[3]["token"])
    return out


def test_windows_follow_the_official_rule(source, scenes, data):
    clips = ClipDataset(source, "train", n_hist=3, n_future=8, with_images=False)  # what training evaluates
    evaluated = [clips[i]["token"] for i in range(len(clips))]
    assert evaluated == official_tokens(data["frames"])
    assert all(clips[i]["scene_start"] for i in range(len(clips)))  # memory resets per NAVSIM scene
    assert f"{fx.NO_ROUTE_FRAME:016x}" not in evaluated  # no-route window dropped
    assert len(scenes) == 20 - 14 + 1 - 1
    first = [source.load_frame(scenes[0], i, with_images=False).token for i in range(NUM_HISTORY + NUM_FUTURE)]
    assert first == [f"{i:016x}" for i in range(14)]


def test_official_token_list_file_filters(data, tmp_path):
    (tmp_path / "navtest.yaml").write_text("tokens:\n  - '0000000000000004'\n  - 'ffffffffffffffff'\n")
    src = NavsimSource(str(data["root"]), split_logs={"test": "mini"}, split_tokens={"test": tmp_path / "navtest.yaml"})
    assert src.scenes("test") == [f"{fx.LOG}@0000000000000004"]


def test_pose_future_path_speed_and_end_of_log(source, scenes):
    f = source.load_frame(scenes[0], 3, with_images=False)
    np.testing.assert_allclose(f.ego.ego2global, fx.ego2global_se2(3), atol=1e-6)  # navsim's SE(2) pose
    expected = np.stack([fx.STEP_M * np.arange(1, 9), np.zeros(8), np.zeros(8)], 1)
    np.testing.assert_allclose(f.ego_future.poses, expected, atol=1e-5)
    np.testing.assert_allclose(f.ego_future.path[:, 0], np.arange(1, 21), atol=1e-5)
    np.testing.assert_allclose(f.ego_future.speed, 5.0, atol=1e-5)
    assert f.ego.command == Command.STRAIGHT and f.timestamp == pytest.approx(1_620_857_000 + 1.5)
    np.testing.assert_allclose(f.ego.velocity, [5.0, 0.0])
    np.testing.assert_allclose(f.ego.acceleration, [0.1, -0.2])
    last = source.load_frame(scenes[-1], 13, with_images=False)  # log frame 18 of 20: one pose left
    assert last.ego_future.valid.tolist() == [True] + [False] * 7
    assert last.ego_future.path_valid.tolist() == [True, True] + [False] * 18  # 2.5 m driven
    assert not last.ego_future.poses[1:].any()


def test_cameras_extrinsics_intrinsics_and_order(source, scenes):
    f = source.load_frame(scenes[0], 3)
    assert f.cameras.names == fx.CAMERAS and f.cameras.image_size == fx.IMAGE_HW
    np.testing.assert_array_equal(f.cameras.images[:, 10, 10, 0], [20 + 25 * c for c in range(8)])
    # a point 10 m straight ahead of CAM_F0 projects to its principal point; CAM_B0 sees it behind
    uv, valid = project_points(np.array([[11.5, 0.0, 1.6]]), f.cameras.ego2img)
    np.testing.assert_allclose(uv[0, 0], fx.K[:2, 2], atol=1e-3)
    assert valid[0, 0] and not valid[7, 0]
    lean = source.load_frame(scenes[0], 3, with_images=False)
    assert lean.cameras.images is None and lean.cameras.image_size == fx.IMAGE_HW


def test_images_served_at_the_model_size_keep_the_projection(data, source, scenes):
    """image_hw on the source (DCT-scaled decoding, intrinsics rescaled) gives the clip the ClipDataset makes by
    resizing the stored images: same ego2img, same pixels (the fixture's images are flat grey levels)."""
    hw = (fx.IMAGE_HW[0] // 2, fx.IMAGE_HW[1] // 2)
    reduced = NavsimSource(str(data["root"]), split_logs={"train": "mini"}, maps_root=str(data["maps"]), image_hw=hw)
    served, resized = (ClipDataset(s, "train", n_hist=3, n_future=8, image_hw=hw)[0] for s in (reduced, source))
    np.testing.assert_allclose(served["ego2img"], resized["ego2img"], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(served["img"], resized["img"], atol=1e-5)
    f = reduced.load_frame(reduced.scenes("train")[0], 3, with_images=False)
    assert f.cameras.image_size == hw
    uv, _ = project_points(np.array([[11.5, 0.0, 1.6]]), f.cameras.ego2img)  # CAM_F0's principal point, rescaled
    np.testing.assert_allclose(uv[0, 0], (fx.K[:2, 2] + 0.5) / 2 - 0.5, atol=1e-3)


@pytest.mark.parametrize("cache, decoded", [(32, "each frame once"), (0, "every frame of every clip")])
def test_overlapping_clips_decode_each_frame_once(data, monkeypatch, cache, decoded):
    """Consecutive NAVSIM windows share 3 of their 4 input frames; with the image cache each is decoded once."""
    src = NavsimSource(
        str(data["root"]),
        split_logs={"train": "mini"},
        maps_root=str(data["maps"]),
        image_hw=(32, 64),
        image_cache=cache,
    )
    clips = ClipDataset(src, "train", n_hist=3, n_future=8, image_hw=(32, 64))
    calls, decode = [], cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda buf, flag: calls.append(flag) or decode(buf, flag))
    frames = set()
    for i in range(len(clips)):  # dataset order = stream order (what SceneStreamSampler gives one worker)
        clips[i]
        start = src._window(clips.windows[i][0]).start
        frames |= set(range(start, start + NUM_HISTORY))
    expected = len(frames) if cache else NUM_HISTORY * len(clips)
    assert len(calls) == src.images.decodes == len(fx.CAMERAS) * expected, decoded
    assert len(src.images._cache) <= cache


def test_agents_classes_tracks_and_futures(source, scenes):
    f = source.load_frame(scenes[0], 3, with_images=False)
    assert [AGENT_CLASSES[i] for i in f.agents.labels] == ["car", "pedestrian", "barrier"]
    assert f.agents.track_ids[0] == stable_track_id("trk_car")
    prev = source.load_frame(scenes[0], 2, with_images=False)
    np.testing.assert_array_equal(prev.agents.track_ids, f.agents.track_ids)
    walk = np.stack([8.0 + fx.STEP_M * np.arange(1, 13), np.full(12, -4.0)], 1)
    np.testing.assert_allclose(f.agents.future[1], walk, atol=1e-5)  # moves with the ego
    assert f.agents.future_valid.all()
    np.testing.assert_allclose(f.agents.velocities[1], [5.0, 0.0])
    end = source.load_frame(scenes[-1], 13, with_images=False)
    assert end.agents.future_valid[0].tolist() == [True] + [False] * 11


@pytest.mark.parametrize("log_frame", [3, 8])
def test_ego_future_boxes_and_agent_futures_equal_navsim(source, scenes, log_frame):
    """SE(2) frames and pyquaternion's heading as navsim converts them; box yaws wrapped (written as -5.8 rad)."""
    golden = GOLDEN["frames"][str(log_frame)]
    f = source.load_frame(scenes[0], log_frame, with_images=False)
    np.testing.assert_allclose(f.ego_future.poses, golden["ego_future"], atol=TOL)
    np.testing.assert_allclose(f.agents.boxes[:, [0, 1, 6]], golden["boxes_xy_yaw"], atol=TOL)
    assert (f.agents.boxes[:, 6] >= -np.pi).all() and (f.agents.boxes[:, 6] < np.pi).all()
    future = np.asarray(golden["agent_future"])
    valid = future[..., 0] < 1e8  # past the end of the log
    np.testing.assert_array_equal(f.agents.future_valid, valid)
    np.testing.assert_allclose(f.agents.future[valid], future[valid], atol=TOL)


@pytest.mark.parametrize("log_frame", [3, 8])
def test_map_centerlines_route_and_speed_limits_equal_the_devkit(source, scenes, log_frame):
    golden = GOLDEN["frames"][str(log_frame)]
    m = source.load_frame(scenes[0], log_frame, with_images=False).map
    ids = m.centerline_ids.tolist()
    for lane_id, pts in golden["baselines"].items():
        np.testing.assert_allclose(m.centerlines[ids.index(int(lane_id))], pts, atol=TOL)
    for lane_id, ring in golden["lane_polygons"].items():
        if int(lane_id) < 100:  # lanes; connector surfaces come from their own layer
            assert any(np.allclose(p, ring, atol=TOL) for p in m.polygons["lane"])
    for layer in ("lane", "lane_connector"):  # polygon ids: each surface is the devkit's polygon of that lane id
        assert len(m.polygon_ids[layer]) == len(m.polygons[layer]) and set(m.polygon_ids[layer]) <= set(ids)
    for lane_id, poly in zip(m.polygon_ids["lane"], m.polygons["lane"]):
        np.testing.assert_allclose(poly, golden["lane_polygons"][str(lane_id)], atol=TOL)
    route = np.asarray(golden["route"])
    route = route[np.r_[True, np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1) > 1e-6]]  # shared joints once
    np.testing.assert_allclose(m.route, route, atol=TOL)
    assert {
        str(b): sorted(str(i) for i, r in zip(ids, m.centerline_roadblock_ids) if r == b) for b in m.route_roadblock_ids
    } == GOLDEN["route_lanes"]
    assert m.route_roadblock_ids.tolist() == [10, 20, 11]
    assert sorted(m.route_lane_ids.tolist()) == sorted(int(i) for i in GOLDEN["speed_limits"])
    for lane_id, limit in GOLDEN["speed_limits"].items():
        got = m.centerline_speed_limits[ids.index(int(lane_id))]
        assert np.isnan(got) if limit is None else got == pytest.approx(limit, abs=TOL)
        assert m.centerline_roadblock_ids[ids.index(int(lane_id))] == int(GOLDEN["roadblock_of"][lane_id])


def test_layers_are_reprojected_to_the_meta_crs(data):
    gpkg = next(data["maps"].rglob("map.gpkg"))
    con = sqlite3.connect(gpkg)
    srs = {r[0] for r in con.execute("SELECT srs_id FROM gpkg_geometry_columns")}
    con.close()
    assert srs == {4326}  # stored as longitude / latitude, as the nuPlan maps
    pkg = GeoPackage(gpkg)
    try:
        crossing = pkg.layer("crosswalks")[0]["geometry"]
    finally:
        pkg.close()
    np.testing.assert_allclose(np.asarray(crossing.exterior.coords), GOLDEN["crosswalk_utm"], atol=TOL)


def test_devkit_layer_names_are_read(data):
    assert set(LAYERS.values()) >= {
        "lane_groups_polygons",
        "lane_group_connectors",
        "lanes_polygons",
        "gen_lane_connectors_scaled_width_polygons",
        "baseline_paths",
    }
    nuplan = NuplanMap(next(data["maps"].rglob("map.gpkg")))
    assert sorted(nuplan.block_ids) == [10, 11, 20]
    assert nuplan.lanes_of[10] == [1, 2] and nuplan.successors[1] == [100]


def test_map_without_meta_crs_or_with_unknown_roadblock_is_an_error(data, tmp_path, source, scenes):
    broken = tmp_path / "map.gpkg"
    broken.write_bytes(next(data["maps"].rglob("map.gpkg")).read_bytes())
    con = sqlite3.connect(broken)
    con.execute("DELETE FROM meta WHERE key='projectedCoordSystem'")
    con.commit()
    con.close()
    with pytest.raises(DataError, match="meta.*projectedCoordSystem"):
        NuplanMap(broken)
    nuplan = NuplanMap(next(data["maps"].rglob("map.gpkg")))
    with pytest.raises(DataError, match="frame 7: field 'roadblock_ids' has roadblock 99"):
        nuplan.query(fx.ego2global_se2(0), ["10", "99"], [], where="log.pkl frame 7")


@pytest.mark.parametrize("route", [["20", "11"], ["10", "11"]])  # starts ahead of the ego / lacks connector 20
def test_route_is_corrected_as_pdm_closed(data, route):
    """navsim route_roadblock_correction on the map's lane_group_connectors graph (goldens: test_pdm_golden_route)."""
    m = NuplanMap(next(data["maps"].rglob("map.gpkg"))).query(fx.ego2global_se2(0), route, [])
    assert m.route_roadblock_ids.tolist() == [10, 20, 11]
    assert sorted(m.route_lane_ids.tolist()) == [1, 2, 3, 4, 100, 101]
    np.testing.assert_allclose(m.route[[0, -1], 0], [-50, 150], atol=1e-3)  # lane 1 -> connector 100 -> lane 3


def test_map_from_geopackage(source, scenes):
    m = source.load_frame(scenes[0], 3, with_images=False).map  # ego at road x = 7.5
    assert m.available and len(m.centerlines) == len(m.centerline_roadblock_ids) == len(m.centerline_speed_limits)
    kinds = {MAP_CLASSES[k] for k in m.line_labels}
    assert kinds == set(MAP_CLASSES)
    divider = [l for l, k in zip(m.lines, m.line_labels) if MAP_CLASSES[k] == "lane_divider"]
    assert len(divider) == 1 and np.allclose(divider[0][:, 1], 1.75, atol=1e-4)
    np.testing.assert_allclose(sorted(divider[0][:, 0]), [-30, 30], atol=1e-4)  # clipped to the BEV range
    crossing = [l for l, k in zip(m.lines, m.line_labels) if MAP_CLASSES[k] == "ped_crossing"][0]
    np.testing.assert_allclose([crossing[:, 0].min(), crossing[:, 0].max()], [12.5, 16.5], atol=1e-4)
    assert sorted(m.route_lane_ids) == [1, 2, 3, 4, 100, 101]
    np.testing.assert_allclose(m.route[:, 1:], 0.0, atol=1e-4)  # lane 1 -> connector 100 -> lane 3, heading 0
    assert m.route[:, 0].max() == pytest.approx(150 - 7.5, abs=1e-3)
    red = m.polygons["red_light"]
    assert len(red) == 1 and np.allclose([red[0][:, 0].min(), red[0][:, 1].max()], [52.5, 1.75], atol=1e-4)
    connectors = dict(zip(m.polygon_ids["lane_connector"].tolist(), m.polygons["lane_connector"]))
    assert len(m.polygon_ids["red_light"]) == 1 and np.allclose(connectors[int(m.polygon_ids["red_light"][0])], red[0])
    assert m.successors[1] == [100] and m.successors[100] == [3]


def test_without_maps_the_map_task_is_disabled(data, caplog, monkeypatch):
    monkeypatch.delenv("NUPLAN_MAPS_ROOT", raising=False)
    monkeypatch.setattr(
        "united.data.sources._WARNED", set()
    )  # the warning is once per process: earlier tests may own it
    src = NavsimSource(str(data["root"]), split_logs={"train": "mini"})
    with caplog.at_level(logging.WARNING):
        f = src.load_frame(src.scenes("train")[0], 3, with_images=False)
    assert not f.map.available and not f.map.lines
    assert "map task disabled" in caplog.text and "red_light" in caplog.text


def test_gpkg_header_is_parsed(data):
    pkg = GeoPackage(next(data["maps"].rglob("map.gpkg")))
    rows = pkg.layer("crosswalks")
    pkg.close()
    assert rows[0]["geometry"].geom_type == "Polygon" and rows[0]["geometry"].area == pytest.approx(28.0, abs=1e-3)
    with pytest.raises(DataError, match="magic"):
        parse_gpkg_geometry(b"XX" + b"\0" * 30, "test")


def rewrite(data, tmp_path, edit):
    """Copy the fixture log with one frame edited, sharing its sensor blobs."""
    frames = pickle.loads(data["log"].read_bytes())
    edit(frames)
    (tmp_path / "navsim_logs" / "mini").mkdir(parents=True)
    (tmp_path / "navsim_logs" / "mini" / f"{fx.LOG}.pkl").write_bytes(pickle.dumps(frames))
    (tmp_path / "sensor_blobs").symlink_to(data["root"] / "sensor_blobs")
    return tmp_path


def test_las_vegas_is_the_strip_map(data, tmp_path):
    root = rewrite(data, tmp_path, lambda fr: [f.__setitem__("map_location", "las_vegas") for f in fr])
    src = NavsimSource(str(root), split_logs={"train": "mini"}, maps_root=str(data["maps"]))
    assert src.load_frame(src.scenes("train")[0], 3, with_images=False).map.available


def test_unknown_class_names_file_frame_and_name(data, tmp_path):
    root = rewrite(data, tmp_path, lambda fr: fr[5]["anns"].__setitem__("gt_names", np.array(["vehicle", "ufo", "x"])))
    with pytest.raises(DataError, match=r"\.pkl frame 5.*gt_names.*'ufo'"):
        NavsimSource(str(root), split_logs={"train": "mini"}).scenes("train")


def test_missing_camera_and_key_raise_or_are_counted(data, tmp_path):
    def edit(fr):
        fr[2]["cams"]["CAM_L1"]["data_path"] = "nowhere.jpg"
        del fr[18]["ego_dynamic_state"]

    root = rewrite(data, tmp_path, edit)
    with pytest.raises(DataError, match=r"frame 2.*cams\.CAM_L1\.data_path"):
        NavsimSource(str(root), split_logs={"train": "mini"}).scenes("train")
    src = NavsimSource(str(root), split_logs={"train": "mini"}, skip_bad_frames=True)
    tokens = [s.split("@")[1] for s in src.scenes("train")]
    assert src.skips.count == 2 and tokens == [f"{i:016x}" for i in (6, 7)]


def test_truncated_and_malicious_pickles_are_refused(tmp_path):
    good = pickle.dumps([{"a": np.arange(3)}])
    (tmp_path / "cut.pkl").write_bytes(good[: len(good) // 2])
    with pytest.raises(DataError, match="cut.pkl"):
        load_pickle(tmp_path / "cut.pkl")

    class Evil:
        def __reduce__(self):
            import os

            return os.system, ("echo pwned",)

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps([Evil()]))
    with pytest.raises(DataError, match="not allowed"):
        load_pickle(tmp_path / "evil.pkl")
    np.testing.assert_array_equal(load_pickle_bytes(tmp_path, good)[0]["a"], np.arange(3))


def load_pickle_bytes(tmp_path, blob):
    (tmp_path / "ok.pkl").write_bytes(blob)
    return load_pickle(tmp_path / "ok.pkl")
