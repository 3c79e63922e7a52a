"""ClipDataset, targets and transforms on the in-memory FakeSource (known frames)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from tests.helpers.fake_source import AGENTS, CROSSING, DIVIDER, FakeSource, image_value
from united.data.clips import ClipDataset
from united.data.geometry import project_points
from united.data.schema import MapData
from united.data.targets import map_targets
from united.data.transforms import denormalize_images, resize_images, resized_ego2img

BEV = (-30.0, 30.0, -15.0, 15.0)


def make_dataset(scenes=(("a", 14),), split="train", **kwargs) -> ClipDataset:
    source = FakeSource({split: list(scenes)}, image_hw=(24, 48))
    return ClipDataset(source, split, bev_range=BEV, perception_range=(-50, 50, -50, 50), **kwargs)


def test_windows_start_at_n_hist_and_short_scene_is_skipped_and_counted(caplog):
    with caplog.at_level(logging.WARNING):
        ds = make_dataset(scenes=(("a", 14), ("short", 11), ("b", 12)), n_hist=3, n_future=8)
    assert ds.windows == [("a", 3), ("a", 4), ("a", 5), ("b", 3)]  # i >= 3 and i + 8 < num_frames
    assert ds[0]["token"] == "a-003" and ds[3]["token"] == "b-003"
    assert ds.scene_lengths == [("a", 3), ("b", 1)]
    assert "skipped 1 of 3 scenes" in caplog.text and "12 frames" in caplog.text


def test_split_without_window_names_root_split_and_lengths():
    with pytest.raises(ValueError, match=r"memory://fake.*'val'.*n_hist=3 \+ 1 \+ n_future=8 = 12 frames"):
        make_dataset(scenes=(("a", 11),), split="val")


def test_history_frames_are_loaded_oldest_first_with_their_images_and_poses():
    ds = make_dataset(image_hw=(12, 24))
    sample = ds[1]  # current frame a-004: frames 1..4
    source = ds.source
    rgb = denormalize_images(sample["img"])  # (T, V, H, W, 3)
    for t, index in enumerate(range(1, 5)):
        for v in range(2):
            assert np.all(rgb[t, v] == image_value(index, v))
        np.testing.assert_array_equal(sample["ego2global"][t], source.load_frame("a", index, False).ego.ego2global)
    np.testing.assert_allclose(sample["timestamp"], [0.5, 1.0, 1.5, 2.0])
    assert sample["img"].shape == (4, 2, 3, 12, 24) and sample["frame_valid"].all()


def test_resized_projection_keeps_relative_image_position():
    source = FakeSource({"train": [("a", 14)]}, num_views=4, image_hw=(96, 192))
    cameras = source.load_frame("a", 5).cameras
    points = np.array([[10.0, 1.0, 0.5], [3.0, -4.0, 2.0], [-6.0, 0.5, 1.0], [0.5, 8.0, 0.0]])
    uv, valid = project_points(points, cameras.ego2img)
    for hw in [(36, 72), (50, 64), (120, 240)]:
        uv2, valid2 = project_points(points, resized_ego2img(cameras, hw))
        np.testing.assert_array_equal(valid, valid2)
        rel, rel2 = (uv + 0.5) / [192, 96], (uv2 + 0.5) / [hw[1], hw[0]]
        np.testing.assert_allclose(rel2[valid], rel[valid], atol=1e-9)
    assert valid.sum() >= 4  # every point is seen by at least one view


def test_resized_image_content_lands_where_the_rescaled_projection_says():
    """A blob drawn at a projected pixel sits, after cv2 resizing, where the rescaled projection puts it."""
    source = FakeSource({"train": [("a", 14)]}, num_views=1, image_hw=(96, 192))
    cameras = source.load_frame("a", 5).cameras
    point = np.array([[12.0, -1.3, 2.1]])
    ((u, v),) = project_points(point, cameras.ego2img)[0][0]
    yy, xx = np.mgrid[0:96, 0:192]
    blob = np.rint(255 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 32.0)).astype(np.uint8)
    for hw in [(36, 72), (48, 96)]:
        small = resize_images(np.repeat(blob[None, ..., None], 3, -1), hw)[0, ..., 0].astype(np.float64)
        ys, xs = np.mgrid[0 : hw[0], 0 : hw[1]]
        centroid = np.array([(small * xs).sum(), (small * ys).sum()]) / small.sum()
        expected = project_points(point, resized_ego2img(cameras, hw))[0][0, 0]
        np.testing.assert_allclose(centroid, expected, atol=0.02)  # plain K scaling is off by ~0.3 px here


def test_agents_outside_perception_range_are_dropped_and_padding_is_masked():
    sample = make_dataset(max_agents=8)[0]
    mask = sample["gt_agent_mask"]
    assert mask.tolist() == [True] * 3 + [False] * 5  # AGENTS at 70 m and 60 m are outside +-50 m
    np.testing.assert_array_equal(sample["gt_track_ids"][:3], [100, 101, 102])
    np.testing.assert_array_equal(sample["gt_labels"], [a[2] for a in AGENTS[:3]] + [-1] * 5)
    np.testing.assert_array_equal(sample["gt_track_ids"][3:], -1)
    assert not sample["gt_boxes"][~mask].any() and not sample["gt_agent_future_mask"][~mask].any()
    np.testing.assert_allclose(sample["gt_boxes"][:3, :2], [a[:2] for a in AGENTS[:3]])
    np.testing.assert_allclose(sample["gt_agent_future"][0, 0], [11.0, 2.0])
    assert sample["gt_agent_future_mask"][:3, -1].tolist() == [False, True, False]


def test_agent_cap_keeps_the_nearest_and_counts_the_dropped(caplog):
    with caplog.at_level(logging.WARNING):
        ds = make_dataset(max_agents=2)
        sample = ds[0]
    np.testing.assert_array_equal(sample["gt_track_ids"], [100, 101])  # 10.2 m and 20.6 m; 31.6 m dropped
    assert ds.targets.dropped["max_agents"] == 1 and "max_agents=2" in caplog.text


def test_map_is_clipped_to_the_bev_range_and_resampled_to_20_points():
    sample = make_dataset(max_map=6)[0]
    mask, pts, labels = sample["gt_map_mask"], sample["gt_map_points"], sample["gt_map_labels"]
    assert mask.sum() == 4 and (labels[~mask] == -1).all() and (labels[mask] >= 0).all()
    kept = pts[mask]
    assert kept.shape == (4, 20, 2)
    assert (kept[..., 0] >= BEV[0] - 1e-6).all() and (kept[..., 0] <= BEV[1] + 1e-6).all()
    assert (kept[..., 1] >= BEV[2] - 1e-6).all() and (kept[..., 1] <= BEV[3] + 1e-6).all()
    divider = kept[0]  # (-40, 3) -> (40, 3) cut at both x bounds, direction kept
    np.testing.assert_allclose(divider[[0, -1]], [[-30, 3], [30, 3]], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(np.diff(divider, axis=0), axis=1), 60 / 19, atol=1e-4)
    crossings = kept[labels[mask] == CROSSING]
    assert len(crossings) == 2
    for ring in crossings:
        np.testing.assert_allclose(ring[0], ring[-1], atol=1e-5)  # closed
    cut = crossings[np.argmin(crossings[:, :, 1].min(1))]
    np.testing.assert_allclose(cut[:, 1].min(), -15.0, atol=1e-5)  # the ring runs along the range border
    edge_gap = np.abs(np.stack([cut[:, 0] - 5, cut[:, 0] - 10, cut[:, 1] + 15, cut[:, 1] + 5])).min(0)
    np.testing.assert_allclose(edge_gap, 0, atol=1e-5)  # every point on the clipped rectangle [5,10]x[-15,-5]
    assert cut[:, 1].max() == pytest.approx(-5.0, abs=1e-5)


def test_map_without_elements_or_unavailable_gives_all_padding():
    empty, _ = map_targets(MapData(), BEV, max_map=3)
    lines = [np.array([[0.0, 0.0], [5.0, 0.0]])]
    unavailable, _ = map_targets(MapData(lines=lines, line_labels=np.array([0]), available=False), BEV, max_map=3)
    for arrays in (empty, unavailable):
        assert not arrays["gt_map_mask"].any() and (arrays["gt_map_labels"] == -1).all()


def test_get_clip_has_history_current_and_imageless_future():
    clip = make_dataset(scenes=(("a", 14),)).get_clip(2)
    assert [f.index for f in clip.history] == [2, 3, 4] and clip.token == "a-005"
    assert [f.index for f in clip.future] == list(range(6, 14))
    assert all(f.cameras.images is None for f in clip.future + clip.frames)


def test_augmentation_changes_images_reproducibly():
    plain = make_dataset()[0]["img"]
    first, second = (make_dataset(augment=True, seed=3)[0]["img"] for _ in range(2))
    np.testing.assert_array_equal(first, second)
    assert np.abs(first - plain).max() > 0.05
    assert np.abs(make_dataset(augment=True, seed=4)[0]["img"] - first).max() > 1e-3


def test_bad_options_and_source_errors_name_the_culprit():
    with pytest.raises(ValueError, match="bev_range"):
        ClipDataset(FakeSource({"train": [("a", 14)]}), "train", bev_range=(10, -10, -5, 5))
    with pytest.raises(ValueError, match="max_map"):
        ClipDataset(FakeSource({"train": [("a", 14)]}), "train", max_map=0)
    ds = ClipDataset(FakeSource({"train": [("a", 14)]}, bad_frames=[("a", 2)]), "train")
    with pytest.raises(FileNotFoundError, match="memory://fake/a/0002.npz"):
        ds[0]


def test_map_cap_keeps_the_elements_nearest_to_the_ego():
    ds = make_dataset(max_map=2)
    labels = ds[0]["gt_map_labels"]
    # the divider (3 m away) and the cut crossing (7.1 m) beat the inner boundary (8.5 m) and crossing (12 m)
    assert labels.tolist() == [DIVIDER, CROSSING] and ds.targets.dropped["max_map"] == 2
