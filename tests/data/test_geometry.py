import json
from pathlib import Path

import numpy as np

from united.data.geometry import (
    box_corners,
    box_polygon_xy,
    planar_pose,
    pose_matrix,
    project_points,
    quaternion_yaw,
    relative_pose,
    resample_polyline,
    transform_boxes,
    transform_points,
    wrap_angle,
)


def test_transform_round_trip_and_relative_pose():
    rng = np.random.default_rng(0)
    a, b = pose_matrix(3.0, -2.0, 0.7), pose_matrix(-5.0, 1.0, -2.1)
    pts = rng.normal(size=(10, 3))
    back = transform_points(transform_points(pts, relative_pose(a, b)), relative_pose(b, a))
    np.testing.assert_allclose(back, pts, atol=1e-9)
    # a point at the origin of frame a lands at a's position seen from the world
    np.testing.assert_allclose(transform_points(np.zeros((1, 2)), a), [[3.0, -2.0]], atol=1e-12)


def test_transform_boxes_moves_centre_and_yaw():
    boxes = np.array([[1.0, 0.0, 0.5, 4.0, 2.0, 1.5, 0.0]])
    out = transform_boxes(boxes, pose_matrix(0, 0, np.pi / 2))
    np.testing.assert_allclose(out[0, :3], [0.0, 1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(out[0, 6] - np.pi / 2), 0.0, atol=1e-12)


def test_box_corners_order_and_extent():
    c = box_corners(np.array([[0.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]]))[0]
    np.testing.assert_allclose(c[:4, :2], [[2, 1], [-2, 1], [-2, -1], [2, -1]])
    np.testing.assert_allclose(c[:4, 2], 0.0)
    np.testing.assert_allclose(c[4:, 2], 2.0)
    rotated = box_polygon_xy(np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 1.0, np.pi / 2]]))[0]
    np.testing.assert_allclose(rotated[0], [-1.0, 2.0], atol=1e-12)  # front-left now points +y


def test_resample_polyline_even_spacing():
    out = resample_polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), 5)
    np.testing.assert_allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), 5.0)
    np.testing.assert_allclose(out[[0, -1]], [[0, 0], [10, 10]])


def test_project_points_drops_points_behind():
    k = np.eye(4)
    k[:3, :3] = [[100, 0, 50], [0, 100, 25], [0, 0, 1]]
    uv, valid = project_points(np.array([[1.0, 0.5, 10.0], [0.0, 0.0, -5.0]]), k[None])
    np.testing.assert_allclose(uv[0, 0], [60.0, 30.0])
    assert valid.tolist() == [[True, False]]


GOLDEN = json.loads((Path(__file__).parents[1] / "fixtures/golden/navsim/golden.json").read_text())["geometry"]


def test_quaternion_yaw_is_pyquaternions():
    """navsim's heading: pyquaternion ``yaw_pitch_roll[0]`` (golden values from pyquaternion 0.9.9)."""
    got = [quaternion_yaw(q) for q in GOLDEN["quaternions"]]
    np.testing.assert_allclose(got, GOLDEN["yaw_pitch_roll_yaw"], atol=1e-9)


def test_planar_pose_relative_equals_navsims_se2_conversion():
    """inv(SE(2) origin) @ SE(2) state = navsim's ``convert_absolute_to_relative_se2_array`` (golden)."""
    origin = pose_matrix(*GOLDEN["se2_origin"])
    rel = [relative_pose(pose_matrix(*s), origin) for s in GOLDEN["se2_states"]]
    got = np.array([[m[0, 3], m[1, 3], np.arctan2(m[1, 0], m[0, 0])] for m in rel])
    np.testing.assert_allclose(got, GOLDEN["se2_relative"], atol=1e-3)


def test_planar_pose_drops_pitch_and_roll():
    tilted = pose_matrix(1.0, 2.0, 0.4, 5.0)
    c, s = np.cos(0.1), np.sin(0.1)
    tilted[:3, :3] = tilted[:3, :3] @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # pitch
    np.testing.assert_allclose(planar_pose(tilted), pose_matrix(1.0, 2.0, 0.4, 5.0), atol=1e-12)
