"""Multi-scale deformable attention (pure PyTorch) and the multi-view Spatial Deformable Attention layer.

`ms_deform_attn` is Deformable-DETR's core on `F.grid_sample(align_corners=False, padding_mode="zeros")` at
2 * loc - 1: a location loc in [0, 1] reads pixel loc * size - 0.5 bilinearly with zeros outside, the
convention of the Deformable-DETR / SparseDrive CUDA kernels, so no compiled op is needed. The spatial layer
uses `bilinear_gather`, the same sampling restricted to the valid (view, keypoint) pairs."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def sample_levels(value_maps: list[torch.Tensor], locations: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear gather over levels and points for G independent groups (batch x heads [x views]).

    value_maps [(G, D, H_l, W_l)], locations (G, Lq, L, P, 2) in [0, 1] (x, y), weights (G, Lq, L, P)
    -> (G, D, Lq). Levels are accumulated one by one so that no (G, D, Lq, L, P) tensor is materialised."""
    out = 0
    for lvl, value in enumerate(value_maps):
        grid = 2 * locations[:, :, lvl] - 1  # (G, Lq, P, 2)
        sampled = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        out = out + (sampled * weights[:, None, :, lvl]).sum(-1)  # (G, D, Lq, P) -> (G, D, Lq)
    return out


def ms_deform_attn(value: torch.Tensor, spatial_shapes: torch.Tensor, sampling_locations: torch.Tensor,
                   attention_weights: torch.Tensor) -> torch.Tensor:
    """Deformable-DETR core. value (B, S, M, D) with S = sum_l H_l W_l, spatial_shapes (L, 2) long [(H_l, W_l)],
    sampling_locations (B, Lq, M, L, P, 2) in [0, 1] as (x, y), attention_weights (B, Lq, M, L, P)
    -> (B, Lq, M*D)."""
    b, s, m, d = value.shape
    _, lq, _, n_lvl, p, _ = sampling_locations.shape
    shapes = [(int(h), int(w)) for h, w in spatial_shapes.tolist()]
    if sum(h * w for h, w in shapes) != s or len(shapes) != n_lvl:
        raise ValueError(f"ms_deform_attn: spatial_shapes {shapes} do not match value S={s} and L={n_lvl}")
    maps = [v.permute(0, 2, 3, 1).reshape(b * m, d, h, w)  # (B*M, D, H_l, W_l)
            for v, (h, w) in zip(value.split([h * w for h, w in shapes], dim=1), shapes)]
    loc = sampling_locations.permute(0, 2, 1, 3, 4, 5).reshape(b * m, lq, n_lvl, p, 2)
    wts = attention_weights.permute(0, 2, 1, 3, 4).reshape(b * m, lq, n_lvl, p)
    out = sample_levels(maps, loc, wts)  # (B*M, D, Lq)
    return out.view(b, m * d, lq).transpose(1, 2)


def project_keypoints(keypoints: torch.Tensor, ego2img: torch.Tensor, image_hw: tuple[int, int],
                      min_depth: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """keypoints (B, N, K, 3) ego metres, ego2img (B, V, 4, 4) -> locations (B, V, N, K, 2) in [0, 1] (x, y)
    and valid (B, V, N, K): in front of the camera by `min_depth` and inside the image. Locations of points
    behind a camera are meaningless (their depth is replaced by 1 only to keep them finite)."""
    h, w = image_hw
    xyz1 = torch.cat([keypoints, torch.ones_like(keypoints[..., :1])], -1)
    cam = torch.einsum("bvij,bnkj->bvnki", ego2img.to(keypoints.dtype), xyz1)  # (B, V, N, K, 4)
    depth = cam[..., 2]
    in_front = depth > min_depth
    loc = cam[..., :2] / torch.where(in_front, depth, torch.ones_like(depth))[..., None] / cam.new_tensor([w, h])
    return loc, in_front & (loc >= 0).all(-1) & (loc <= 1).all(-1)


def bilinear_gather(rows: torch.Tensor, hw: tuple[int, int], image: torch.Tensor, loc: torch.Tensor) -> torch.Tensor:
    """Sparse equivalent of grid_sample(align_corners=False, zeros) for S scattered samples.

    rows (G*H*W, C): G images flattened channels-last; image (S,) long index into G; loc (S, 2) in [0, 1]
    (x, y) -> (S, C). Corners outside the image get zero weight (zero padding). The gather and the weighted
    corner sum are one fused `embedding_bag` (several times faster than indexing + einsum on CPU)."""
    h, w = hw
    xy = loc * loc.new_tensor([w, h]) - 0.5  # (S, 2) pixel coordinates; pixel centres at integers
    corner = xy.detach().floor()[:, None] + xy.new_tensor([[0, 0], [1, 0], [0, 1], [1, 1]])  # (S, 4, 2)
    weight = (1 - (xy[:, None] - corner).abs()).prod(-1)  # (S, 4) bilinear weights; gradient to loc
    cx, cy = corner.long().unbind(-1)
    inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
    idx = image[:, None] * (h * w) + cy.clamp(0, h - 1) * w + cx.clamp(0, w - 1)
    return F.embedding_bag(idx, rows, per_sample_weights=weight * inside, mode="sum")


class SpatialDeformableAttention(nn.Module):
    """Projects each query's 3-D keypoints into every view and aggregates multi-view multi-scale features.

    Weights over views x levels x keypoints per head: logits = W(ReLU(q + E(p_k))) + W_c(camera_v), where E
    embeds the keypoint (absolute position and offset to the query's keypoint centroid) so that the layer
    works for any number K of keypoints per task; W_c embeds each view's normalised projection matrix
    (SparseDrive's camera embedding, added linearly as there). Softmax runs over all V*L*K entries and the
    invalid ones (behind the camera / outside the image) are zeroed *after* the softmax, without
    renormalising, as in SparseDrive: a query seen by few keypoints gets a smaller update and a query seen by
    none gets exactly zero instead of NaN. Only valid (view, keypoint) samples are gathered (a keypoint is
    usually inside 1-2 of the V views), which is exact and several times cheaper than dense grid_sample;
    features in channels_last memory format (as ImageBackbone returns them) avoid a per-call layout copy.
    There is no value projection (the FPN output already is one, as in SparseDrive); the caller adds the
    residual."""

    def __init__(self, dim: int = 256, num_heads: int = 8, num_levels: int = 4, num_views: int = 6,
                 dropout: float = 0.1, position_scale: float = 50.0, min_depth: float = 0.1):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"SpatialDeformableAttention: dim={dim} must be divisible by num_heads={num_heads}")
        self.dim, self.num_heads, self.num_levels, self.num_views = dim, num_heads, num_levels, num_views
        self.position_scale, self.min_depth = position_scale, min_depth
        self.point_embed = nn.Linear(6, dim)
        self.camera_embed = nn.Sequential(nn.Linear(12, dim), nn.ReLU(), nn.Linear(dim, num_levels * num_heads))
        self.weights_fc = nn.Linear(dim, num_levels * num_heads)
        self.output_proj = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        nn.init.zeros_(self.weights_fc.weight)  # uniform weights at init (Deformable-DETR)
        nn.init.zeros_(self.weights_fc.bias)

    def forward(self, query: torch.Tensor, keypoints: torch.Tensor, features: list[torch.Tensor],
                ego2img: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
        """query (B, N, C), keypoints (B, N, K, 3) ego metres, features [(B*V, C, H_l, W_l)],
        ego2img (B, V, 4, 4), image_hw (H, W) -> (B, N, C)."""
        self._check(query, keypoints, features, ego2img)
        b, n, c = query.shape
        v, m = self.num_views, self.num_heads
        loc, valid = project_keypoints(keypoints, ego2img, image_hw, self.min_depth)  # (B,V,N,K,2), (B,V,N,K)
        point_logits, cam_logits = self.attention_logits(query, keypoints, ego2img, image_hw)
        bi, vi, ni, ki = valid.nonzero(as_tuple=True)  # the S valid samples
        # softmax over V*L*K per head without the dense (B, V, N, K, L, M) tensor: the logits are a sum of a
        # point term and a camera term, so the normaliser factorises: log Z = logsumexp_l(lse_k(a) + lse_v(c)).
        log_z = (point_logits.logsumexp(2) + cam_logits.logsumexp(1)[:, None]).logsumexp(2)  # (B, N, M)
        sample_w = (point_logits[bi, ni, ki] + cam_logits[bi, vi] - log_z[bi, ni][:, None]).exp()  # (S, L, M)
        sample_loc = loc[bi, vi, ni, ki]  # (S, 2)
        image = bi * v + vi
        gathered = 0
        for lvl, f in enumerate(features):
            rows = f.permute(0, 2, 3, 1).reshape(-1, c)  # (B*V*H*W, C); free for channels_last
            feat = bilinear_gather(rows, tuple(f.shape[-2:]), image, sample_loc).view(-1, m, c // m)
            gathered = gathered + feat * sample_w[:, lvl, :, None]  # (S, M, D); heads own channel groups
        out = query.new_zeros(b * n, c).index_add_(0, bi * n + ni, gathered.reshape(-1, c))  # sum views, keypoints
        return self.dropout(self.output_proj(out.view(b, n, c)))

    def attention_logits(self, query, keypoints, ego2img, image_hw) -> tuple[torch.Tensor, torch.Tensor]:
        """-> point logits (B, N, K, L, M) and camera logits (B, V, L, M); the attention weight of
        (view v, level l, keypoint k) for head m is softmax over all V*L*K of their sum."""
        b, n, k, _ = keypoints.shape
        v, m, n_lvl = ego2img.shape[1], self.num_heads, self.num_levels
        centroid = keypoints.mean(2, keepdim=True)
        point = torch.cat([keypoints / self.position_scale, keypoints - centroid], -1)  # (B, N, K, 6)
        point_logits = self.weights_fc(torch.relu(query[:, :, None] + self.point_embed(point)))  # (B, N, K, L*M)
        h, w = image_hw
        cam = (ego2img[:, :, :3] / ego2img.new_tensor([w, h, 1.0])[:, None]).flatten(2)  # (B, V, 12) pixel-free
        cam_logits = self.camera_embed(cam.to(query.dtype))  # (B, V, L*M)
        return point_logits.view(b, n, k, n_lvl, m), cam_logits.view(b, v, n_lvl, m)

    def _check(self, query, keypoints, features, ego2img) -> None:
        b, n, c = query.shape
        v = self.num_views
        if c != self.dim or keypoints.shape[:2] != (b, n) or keypoints.shape[-1] != 3:
            raise ValueError(f"SpatialDeformableAttention: query {tuple(query.shape)} (dim {self.dim}) and "
                             f"keypoints {tuple(keypoints.shape)} must be (B, N, C) and (B, N, K, 3)")
        if ego2img.shape != (b, v, 4, 4):
            raise ValueError(f"SpatialDeformableAttention: ego2img must be (B={b}, num_views={v}, 4, 4), "
                             f"got {tuple(ego2img.shape)}")
        if len(features) != self.num_levels or any(f.shape[:2] != (b * v, c) for f in features):
            raise ValueError(f"SpatialDeformableAttention: need {self.num_levels} feature levels of shape "
                             f"(B*V={b * v}, C={c}, H, W), got {[tuple(f.shape) for f in features]}")
