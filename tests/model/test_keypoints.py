"""Keypoint geometry: box keypoints, rotation by yaw, projection into a known camera, each task's keypoint module."""

import math

import pytest
import torch
import torch.nn.functional as F

from tests.model.test_deform_attn import CX, CY, F_PIX, IMG_HW, camera_ego2img
from united.model.deform_attn import project_keypoints
from united.model.keypoints import PolylineKeypoints, box_keypoints, polyline_keypoints
from united.model.normalize import AGENT_DIM
from united.model.tasks import MAX_KEYPOINT_OFFSET_M, TASKS

# A 4 x 2 x 1.6 m box 10 m ahead of the camera (camera at z = 1.5, box centre at z = 1.5).
BOX = [10.0, 0.0, 1.5, 4.0, 2.0, 1.6]


def test_box_keypoints_yaw_zero_and_rotated():
    kp0 = box_keypoints(torch.tensor([[BOX + [0.0]]]))[0, 0]
    expected0 = torch.tensor(
        [[10, 0, 1.5], [11.8, 0, 1.5], [8.2, 0, 1.5], [10, 0.9, 1.5], [10, -0.9, 1.5], [10, 0, 2.22], [10, 0, 0.78]]
    )
    torch.testing.assert_close(kp0, expected0)
    # yaw = pi/2: the heading (length axis) points to +y, the box's left (width axis) to -x. A sin/cos swap
    # (Sparse4D's anchor_projection bug) would leave this box unrotated.
    kp90 = box_keypoints(torch.tensor([[BOX + [math.pi / 2]]]))[0, 0]
    expected90 = torch.tensor(
        [[10, 0, 1.5], [10, 1.8, 1.5], [10, -1.8, 1.5], [9.1, 0, 1.5], [10.9, 0, 1.5], [10, 0, 2.22], [10, 0, 0.78]]
    )
    torch.testing.assert_close(kp90, expected90)


def test_box_keypoints_append_learned_fractions():
    learned = torch.tensor([[[[0.5, 0.5, 0.0]]]])  # front-left top-view corner
    kp = box_keypoints(torch.tensor([[BOX + [0.0]]]), learned)
    assert kp.shape == (1, 1, 8, 3)
    torch.testing.assert_close(kp[0, 0, -1], torch.tensor([12.0, 1.0, 1.5]))
    with pytest.raises(ValueError, match="boxes7"):
        box_keypoints(torch.zeros(1, 1, 11))


def test_box_keypoints_project_to_expected_pixels():
    ego2img = camera_ego2img(0.0)[None, None]  # forward camera
    for yaw, expected in [
        (0.0, [(CX, CY), (CX, CY), (CX - F_PIX * 0.9 / 10, CY), (CX, CY - F_PIX * 0.72 / 10)]),
        (math.pi / 2, [(CX, CY), (CX - F_PIX * 1.8 / 10, CY), (CX, CY), (CX, CY - F_PIX * 0.72 / 10)]),
    ]:
        kp = box_keypoints(torch.tensor([[BOX + [yaw]]]))
        loc, valid = project_keypoints(kp, ego2img, IMG_HW)
        uv = loc[0, 0, 0] * torch.tensor([IMG_HW[1], IMG_HW[0]]) - 0.5  # back to pixels (integer = pixel centre)
        assert valid.all()
        # centre, front (+0.45 l), left (+0.45 w), top (+0.45 h)
        torch.testing.assert_close(uv[[0, 1, 3, 5]], torch.tensor(expected), atol=1e-3, rtol=0)


def test_projection_marks_behind_and_outside_invalid():
    ego2img = camera_ego2img(0.0)[None, None]
    points = torch.tensor([[[[10.0, 0, 1.5], [-10.0, 0, 1.5], [10.0, 50.0, 1.5], [0.05, 0, 1.5]]]])
    _, valid = project_keypoints(points, ego2img, IMG_HW)
    assert valid[0, 0, 0].tolist() == [True, False, False, False]  # ahead / behind / off-image / too close


def test_polyline_keypoints_layout():
    pts = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])  # (1, 1, 2, 2)
    kp = polyline_keypoints(pts, [0.0, 0.5])
    torch.testing.assert_close(kp[0, 0], torch.tensor([[1.0, 2, 0], [1, 2, 0.5], [3, 4, 0], [3, 4, 0.5]]))
    torch.testing.assert_close(polyline_keypoints(pts, [0.3])[0, 0], torch.tensor([[1.0, 2, 0.3], [3, 4, 0.3]]))


def test_task_keypoints_shapes_and_initial_offsets():
    """Each task's keypoint module as its spec builds it from the decoder options."""
    torch.manual_seed(0)
    options = {"num_learnable_pts": 6, "map_offsets": 2, "map_heights": (0.0, 1.0), "plan_heights": (0.0,)}
    query = torch.randn(2, 3, 16)
    boxes = torch.tensor(BOX + [0.3]).expand(2, 3, 7)
    agent_kp = TASKS["agent"].keypoints(16, AGENT_DIM, **options)
    agent = agent_kp(boxes, query)
    assert agent.shape == (2, 3, agent_kp.num_keypoints, 3) == (2, 3, 13, 3)
    torch.testing.assert_close(agent[..., :7, :], box_keypoints(boxes))  # fixed part first
    learned = agent[..., 7:, :] - boxes[..., None, :3]
    assert (learned.norm(dim=-1) <= 0.5 * torch.tensor(BOX[3:6]).norm() + 1e-5).all()  # inside the box
    polylines = torch.randn(2, 3, 5, 2)
    map_kp = TASKS["map"].keypoints(16, 5, **options)
    map_points = map_kp(polylines, query)
    assert map_points.shape == (2, 3, map_kp.num_keypoints, 3) == (2, 3, 5 * 3 * 2, 3)
    # zero-initialised offsets: every lifted copy starts on its anchor point
    torch.testing.assert_close(map_points[..., :2].view(2, 3, 5, 6, 2), polylines[..., None, :].expand(2, 3, 5, 6, 2))
    for name in ("plan", "path", "traj"):  # waypoints: no learned offsets, at the plan heights
        waypoints = torch.randn(2, 3, 4, 2)
        torch.testing.assert_close(TASKS[name].keypoints(16, 4, **options)(waypoints, query), F.pad(waypoints, (0, 1)))


def test_map_keypoint_offsets_are_bounded_and_learnable():
    torch.manual_seed(1)
    map_kp = TASKS["map"].keypoints(8, 3, map_offsets=1, map_heights=(0.0,))
    torch.nn.init.normal_(map_kp.offset_fc.weight, std=100.0)
    kp = map_kp(torch.zeros(1, 4, 3, 2), torch.randn(1, 4, 8))
    moved = kp[0, :, 1::2, :2]  # the offset copies
    assert moved.abs().max() <= MAX_KEYPOINT_OFFSET_M and moved.abs().max() > MAX_KEYPOINT_OFFSET_M / 2


def test_polyline_keypoints_reject_another_point_count():
    map_kp = PolylineKeypoints(8, 20, 1, (0.0,), MAX_KEYPOINT_OFFSET_M)
    with pytest.raises(ValueError, match=r"\(B, N, 20, 2\)"):
        map_kp(torch.zeros(1, 1, 10, 2), torch.zeros(1, 1, 8))
