"""Keypoints read the pixels the synthetic renderer drew them at: the model's projection follows the data's pixel
convention (integer pixel coordinates are pixel centres, src/united/data/transforms.py) in every view; the FPN
levels share it, as a location in [0, 1] reads every level (`bilinear_gather`)."""

from __future__ import annotations

import numpy as np
import torch

from united.data.synthetic import SyntheticSource
from united.data.synthetic.render import CLASS_COLOURS
from united.data.synthetic.rigs import rig_cameras
from united.model.deform_attn import MultiViewFeatures, bilinear_gather, project_keypoints
from united.model.keypoints import box_keypoints


def read(images: torch.Tensor, ego2img: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """The spatial attention's read (`project_keypoints` + `bilinear_gather`) of `images` (V, C, H, W) at ego points
    (P, 3) -> (V, P, C), zero where a point is outside a view."""
    hw = tuple(images.shape[-2:])
    views = MultiViewFeatures.build([images], ego2img[None], hw)
    loc, valid = project_keypoints(points[None, :, None], ego2img[None], hw)
    loc, valid = loc[0, :, :, 0], valid[0, :, :, 0]  # (V, P, 2), (V, P)
    v, p = valid.shape
    image = torch.arange(v).repeat_interleave(p)
    got = bilinear_gather(
        views.rows, views.level_shapes, views.level_start, image, loc.reshape(-1, 2), torch.ones(v * p, 1, 1)
    )
    return got.view(v, p, -1) * valid[..., None]


def test_a_point_reads_the_pixel_it_projects_to_in_every_view():
    """A 3-D point that projects onto the centre of pixel (u, v) must read exactly that pixel: a half-pixel slip
    (dividing u by W instead of using (u + 0.5) / W) reads a quarter of it."""
    h, w = 64, 128
    cams = rig_cameras("nuscenes6", (h, w))
    ego2img = torch.tensor(cams.ego2img, dtype=torch.float32)
    pixel = np.array([37.0, 21.0])  # (u, v), not the principal point
    images = torch.zeros(cams.num_views, 1, h, w)
    images[:, 0, int(pixel[1]), int(pixel[0])] = 1.0
    cam2ego = cams.cam2ego.astype(np.float64)
    k_inv = np.linalg.inv(cams.intrinsics.astype(np.float64))
    for view in range(cams.num_views):
        ray = k_inv[view] @ np.array([*pixel, 1.0]) * 12.0  # 12 m deep in camera `view`
        point = torch.tensor(cam2ego[view, :3, :3] @ ray + cam2ego[view, :3, 3], dtype=torch.float32)
        got = read(images, ego2img, point[None])[view, 0, 0]
        assert abs(float(got) - 1.0) < 1e-4, f"view {view}: the point reads {float(got):.3f} of its pixel"


def test_box_keypoints_read_their_box_colour_in_the_rendered_views(tiny_world):
    """Every nearby GT box's centre keypoint, projected by the model, reads the box's class colour in the stored
    rendered images (32 x 64, not resized)."""
    source = SyntheticSource(tiny_world["root"])
    checked, hits = 0, 0
    for scene in source.scenes("train"):
        for index in range(0, source.num_frames(scene), 5):
            frame = source.load_frame(scene, index)
            boxes = torch.tensor(frame.agents.boxes, dtype=torch.float32)
            near = (boxes[:, :2].norm(dim=1) < 25.0) & (boxes[:, 3:5].amin(1) > 1.0)
            if not near.any():
                continue
            centre = box_keypoints(boxes[None, near])[0, :, 0]  # (N, 3) the fixed centre keypoint
            images = torch.tensor(frame.cameras.images, dtype=torch.float32).permute(0, 3, 1, 2)
            ego2img = torch.tensor(frame.cameras.ego2img, dtype=torch.float32)
            colour = read(images, ego2img, centre)  # (V, N, 3)
            seen = colour.abs().sum(-1) > 0
            want = torch.tensor(CLASS_COLOURS[frame.agents.labels[near.numpy()]])  # (N, 3)
            cosine = torch.nn.functional.cosine_similarity(colour, want[None].expand_as(colour), dim=-1)
            checked += int(seen.sum())
            hits += int((cosine[seen] > 0.995).sum())
    assert checked >= 10, f"only {checked} box centres in view: the tiny world changed"
    assert hits >= 0.8 * checked, f"{hits} of {checked} box centres read their box colour"
