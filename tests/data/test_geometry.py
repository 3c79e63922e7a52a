import numpy as np

from united.data.geometry import (box_corners, box_polygon_xy, pose_matrix, project_points, relative_pose,
                                  resample_polyline, transform_boxes, transform_points, wrap_angle)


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
