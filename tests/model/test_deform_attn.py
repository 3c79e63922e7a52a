"""Multi-scale deformable attention against naive references; Spatial Deformable Attention semantics."""

import math

import pytest
import torch
import torch.nn.functional as F

from united.model.deform_attn import (
    MultiViewFeatures,
    SpatialDeformableAttention,
    bilinear_gather,
    camera_projection,
    ms_deform_attn,
    project_keypoints,
)
from united.model.keypoints import BoxKeypoints, PolylineKeypoints

F_PIX, CX, CY, IMG_HW = 100.0, 64.0, 32.0, (64, 128)


def camera_ego2img(yaw: float) -> torch.Tensor:
    """(4, 4) ego->pixel of a pinhole camera at (0, 0, 1.5) looking along ego yaw (OpenCV axes)."""
    c, s = math.cos(yaw), math.sin(yaw)
    cam2ego = torch.eye(4, dtype=torch.float64)
    cam2ego[:3, :3] = torch.tensor([[s, 0, c], [-c, 0, s], [0, -1, 0]], dtype=torch.float64)  # cols: right, down, fwd
    cam2ego[2, 3] = 1.5
    k = torch.eye(4, dtype=torch.float64)
    k[:3, :3] = torch.tensor([[F_PIX, 0, CX], [0, F_PIX, CY], [0, 0, 1]], dtype=torch.float64)
    return (k @ torch.linalg.inv(cam2ego)).float()


def naive_bilinear(img: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """img (D, H, W); loc (x, y) in [0, 1] with align_corners=False and zero padding -> (D,)."""
    d, h, w = img.shape
    px, py = x * w - 0.5, y * h - 0.5
    x0, y0 = math.floor(px), math.floor(py)
    out = torch.zeros(d, dtype=img.dtype)
    for xi, yi in ((x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)):
        if 0 <= xi < w and 0 <= yi < h:
            out += (1 - abs(px - xi)) * (1 - abs(py - yi)) * img[:, yi, xi]
    return out


def test_ms_deform_attn_matches_naive_loop():
    torch.manual_seed(0)
    shapes = torch.tensor([[5, 7], [3, 4]])
    b, lq, m, d, p = 2, 3, 2, 4, 3
    value = torch.randn(b, int((shapes[:, 0] * shapes[:, 1]).sum()), m, d, dtype=torch.float64)
    loc = torch.rand(b, lq, m, 2, p, 2, dtype=torch.float64) * 1.2 - 0.1  # some samples fall off the border
    wts = torch.rand(b, lq, m, 2, p, dtype=torch.float64)
    out = ms_deform_attn(value, shapes, loc, wts)
    levels = value.split([h * w for h, w in shapes.tolist()], dim=1)
    expected = torch.zeros(b, lq, m, d, dtype=torch.float64)
    for bi in range(b):
        for q in range(lq):
            for head in range(m):
                for lvl, (h, w) in enumerate(shapes.tolist()):
                    img = levels[lvl][bi, :, head].T.reshape(d, h, w)
                    for pt in range(p):
                        x, y = loc[bi, q, head, lvl, pt].tolist()
                        expected[bi, q, head] += wts[bi, q, head, lvl, pt] * naive_bilinear(img, x, y)
    assert out.shape == (b, lq, m * d)
    torch.testing.assert_close(out, expected.view(b, lq, m * d), atol=1e-5, rtol=0)


def test_ms_deform_attn_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="spatial_shapes"):
        ms_deform_attn(
            torch.zeros(1, 10, 1, 2), torch.tensor([[3, 3]]), torch.zeros(1, 1, 1, 1, 1, 2), torch.zeros(1, 1, 1, 1, 1)
        )


def test_bilinear_gather_matches_grid_sample_values_and_gradients():
    """One gather over every level and head equals grid_sample per level, weighted per head and summed."""
    torch.manual_seed(1)
    g, c, m, shapes = 3, 6, 2, [(6, 9), (3, 5)]
    feats = [torch.randn(g, c, h, w, dtype=torch.float64, requires_grad=True) for h, w in shapes]
    image = torch.tensor([0, 1, 2, 2, 0])
    loc = (torch.rand(5, 2, dtype=torch.float64) * 1.1 - 0.05).requires_grad_()  # some corners off the border
    weights = torch.rand(5, len(shapes), m, dtype=torch.float64, requires_grad=True)
    rows = torch.cat([f.permute(0, 2, 3, 1).reshape(-1, c) for f in feats])
    ours = bilinear_gather(rows, tuple(shapes), (0, g * 6 * 9), image, loc, weights)  # (S, C)

    def reference(i, gi):
        return sum(
            (
                F.grid_sample(f[gi : gi + 1], 2 * loc[i].view(1, 1, 1, 2) - 1, align_corners=False)[0, :, 0, 0].view(
                    m, -1
                )
                * weights[i, lvl, :, None]
            ).flatten()
            for lvl, f in enumerate(feats)
        )

    ref = torch.stack([reference(i, gi) for i, gi in enumerate(image.tolist())])
    torch.testing.assert_close(ours, ref)
    inputs = (*feats, loc, weights)
    for a, r in zip(torch.autograd.grad((ours * ours).sum(), inputs), torch.autograd.grad((ref * ref).sum(), inputs)):
        torch.testing.assert_close(a, r)


def rig(v: int) -> torch.Tensor:
    """(1, V, 4, 4) cameras evenly spread in yaw."""
    return torch.stack([camera_ego2img(2 * math.pi * i / v) for i in range(v)])[None]


def random_features(b, v, c, shapes, seed=2):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b * v, c, h, w, generator=g) for h, w in shapes]


def dense_reference(sda, query, keypoints, feats, ego2img):
    """The same layer written densely from its definition: logits W(ReLU(q + E(p_k))) + W_c(camera_v), a softmax
    over all V*L*K entries, invalid entries zeroed after it, then the Deformable-DETR core one view at a time."""
    b, n, c = query.shape
    v, m, k, n_lvl = ego2img.shape[1], sda.num_heads, keypoints.shape[2], sda.num_levels
    loc, valid = project_keypoints(keypoints, ego2img, IMG_HW)
    point = torch.cat([keypoints / sda.position_scale, keypoints - keypoints.mean(2, keepdim=True)], -1)
    point_logits = sda.weights_fc(torch.relu(query[:, :, None] + sda.point_embed(point))).view(b, n, k, n_lvl, m)
    cam = camera_projection(ego2img, IMG_HW).flatten(2)  # (B, V, 12)
    cam_logits = sda.camera_embed(cam).view(b, v, n_lvl, m)
    logits = point_logits[:, None] + cam_logits[:, :, None, None]  # (B, V, N, K, L, M)
    weights = logits.permute(0, 2, 5, 1, 3, 4).reshape(b, n, m, -1).softmax(-1)  # dense softmax over V*K*L
    weights = weights.view(b, n, m, v, k, n_lvl).permute(0, 3, 1, 4, 5, 2) * valid[..., None, None]
    shapes = torch.tensor([f.shape[-2:] for f in feats])
    out = 0
    for view in range(v):
        value = torch.cat([f.view(b, -1, c, *f.shape[-2:])[:, view].flatten(2) for f in feats], 2)  # (B, C, S)
        value = value.transpose(1, 2).reshape(b, -1, m, c // m)
        vloc = loc[:, view, :, None, None].expand(b, n, m, n_lvl, k, 2)
        out = out + ms_deform_attn(value, shapes, vloc, weights[:, view].permute(0, 1, 4, 3, 2))
    return sda.output_proj(out)


def scattered_keypoints(b, n, k):
    return torch.randn(b, n, k, 3) * torch.tensor([8.0, 8.0, 0.5]) + torch.tensor([0, 0, 1.5])


def test_spatial_attention_equals_dense_reference_for_groups_of_keypoints():
    """Two groups of queries (tasks) with different keypoint counts in one call: each query equals the dense
    reference of its own group."""
    torch.manual_seed(3)
    b, v, c = 2, 4, 16
    sda = SpatialDeformableAttention(dim=c, num_heads=4, num_levels=2, num_views=v).eval()
    torch.nn.init.normal_(sda.weights_fc.weight)  # non-uniform weights so that the per-head layout matters
    query = torch.randn(b, 6 + 3, c)
    keypoints = [scattered_keypoints(b, 6, 5), scattered_keypoints(b, 3, 7)]
    ego2img = rig(v).expand(b, -1, -1, -1)
    feats = random_features(b, v, c, [(8, 16), (4, 8)])
    assert project_keypoints(keypoints[0], ego2img, IMG_HW)[1].any(1).float().mean() > 0.5  # most points seen
    ours = sda(query, keypoints, MultiViewFeatures.build(feats, ego2img, IMG_HW))
    want = torch.cat(
        [
            dense_reference(sda, query[:, :6], keypoints[0], feats, ego2img),
            dense_reference(sda, query[:, 6:], keypoints[1], feats, ego2img),
        ],
        1,
    )
    torch.testing.assert_close(ours, want, atol=1e-5, rtol=1e-5)


def test_views_are_prepared_once_per_frame():
    """The camera embedding of a frame runs once however many calls (denoising steps) read the frame."""
    torch.manual_seed(6)
    sda = SpatialDeformableAttention(dim=8, num_heads=2, num_levels=1, num_views=2).eval()
    calls = []
    sda.camera_embed.register_forward_hook(lambda *_: calls.append(1))
    views = MultiViewFeatures.build(random_features(1, 2, 8, [(4, 8)]), rig(2), IMG_HW)
    query, kp = torch.randn(1, 3, 8), [scattered_keypoints(1, 3, 4)]
    first = sda(query, kp, views)
    torch.testing.assert_close(sda(query, kp, views), first)
    assert len(calls) == 1
    assert views.projection.dtype == torch.float32 and views.rows.shape == (2 * 4 * 8, 8)
    torch.testing.assert_close(views.projection, camera_projection(rig(2).double(), IMG_HW))  # float64 in, float32


def test_points_behind_camera_get_zero_weight():
    torch.manual_seed(4)
    c = 8
    sda = SpatialDeformableAttention(dim=c, num_heads=2, num_levels=1, num_views=1).eval()
    ego2img = camera_ego2img(0.0)[None, None]
    behind = torch.tensor([[[[-10.0, 2.0, 0.5]]]])  # 10 m behind the forward camera
    ahead = torch.tensor([[[[10.0, -2.0, 2.5]]]])  # its mirror image in front of the camera
    cam = ego2img[0, 0] @ torch.tensor([-10.0, 2.0, 0.5, 1.0])
    wrong_u, wrong_v = (cam[:2] / cam[2]).tolist()  # where a division by the negative depth would land
    assert 0 < wrong_u < IMG_HW[1] and 0 < wrong_v < IMG_HW[0]
    feats = random_features(1, 1, c, [(16, 32)])
    perturbed = [f.clone() for f in feats]
    col, row = int(wrong_u / IMG_HW[1] * 32), int(wrong_v / IMG_HW[0] * 16)
    perturbed[0][..., row - 1 : row + 2, col - 1 : col + 2] += 5.0
    query = torch.randn(1, 1, c)
    run = lambda kp, f: sda(query, [kp], MultiViewFeatures.build(f, ego2img, IMG_HW))
    torch.testing.assert_close(run(behind, feats), run(behind, perturbed))
    torch.testing.assert_close(run(behind, feats), sda.output_proj.bias.view(1, 1, c))  # nothing gathered
    assert not torch.allclose(run(ahead, feats), run(ahead, perturbed))  # the same patch matters when visible


def test_gradients_reach_query_offsets_and_features():
    torch.manual_seed(5)
    b, v, c = 1, 3, 16
    box_kp, map_kp = BoxKeypoints(c, 2), PolylineKeypoints(c, 4, 1, (-0.5, 0.0, 0.5), 2.0)
    sda = SpatialDeformableAttention(dim=c, num_heads=4, num_levels=2, num_views=v)
    torch.nn.init.normal_(sda.weights_fc.weight)
    query = torch.randn(b, 5, c, requires_grad=True)
    feats = [f.requires_grad_() for f in random_features(b, v, c, [(8, 16), (4, 8)])]
    boxes = torch.tensor([[[8.0, 1.0, 1.0, 4.0, 2.0, 1.6, 0.3]]]).expand(b, 5, 7)
    polylines = torch.randn(b, 5, 4, 2) * 3 + torch.tensor([8.0, 0.0])
    views = MultiViewFeatures.build(feats, rig(v), IMG_HW)
    keypoints = [box_kp(boxes[:, :2], query[:, :2]), map_kp(polylines[:, 2:], query[:, 2:])]
    sda(query, keypoints, views).square().sum().backward()
    params = {
        "query": query,
        "box offsets": box_kp.fraction_fc.weight,
        "map offsets": map_kp.offset_fc.weight,
        "feature level 0": feats[0],
        "feature level 1": feats[1],
        "weights_fc": sda.weights_fc.weight,
        "camera_embed": sda.camera_embed[0].weight,
    }
    for name, p in params.items():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_spatial_attention_rejects_bad_shapes():
    sda = SpatialDeformableAttention(dim=8, num_heads=2, num_levels=1, num_views=2)
    feats = random_features(1, 2, 8, [(4, 8)])
    kp = [torch.zeros(1, 3, 4, 3)]
    with pytest.raises(ValueError, match="num_views=2"):
        sda(torch.zeros(1, 3, 8), kp, MultiViewFeatures.build(random_features(1, 3, 8, [(4, 8)]), rig(3), IMG_HW))
    with pytest.raises(ValueError, match="feature levels"):
        sda(torch.zeros(1, 3, 8), kp, MultiViewFeatures.build(feats * 2, rig(2), IMG_HW))
    with pytest.raises(ValueError, match="sum N_g = N"):
        sda(torch.zeros(1, 4, 8), kp, MultiViewFeatures.build(feats, rig(2), IMG_HW))
    with pytest.raises(ValueError, match="MultiViewFeatures"):
        MultiViewFeatures.build(feats, rig(3), IMG_HW)
