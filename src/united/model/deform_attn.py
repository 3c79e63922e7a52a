"""Multi-scale deformable attention (pure PyTorch) and the multi-view Spatial Deformable Attention layer.

`ms_deform_attn` is Deformable-DETR's core on `F.grid_sample(align_corners=False, padding_mode="zeros")` at
2 * loc - 1: a location loc in [0, 1] reads pixel loc * size - 0.5 bilinearly with zeros outside, the
convention of the Deformable-DETR / SparseDrive CUDA kernels, so no compiled op is needed. The spatial layer
uses `bilinear_gather`, the same sampling restricted to the valid (view, keypoint) pairs."""

from __future__ import annotations

from dataclasses import dataclass, field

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


def ms_deform_attn(
    value: torch.Tensor, spatial_shapes: torch.Tensor, sampling_locations: torch.Tensor, attention_weights: torch.Tensor
) -> torch.Tensor:
    """Deformable-DETR core. value (B, S, M, D) with S = sum_l H_l W_l, spatial_shapes (L, 2) long [(H_l, W_l)],
    sampling_locations (B, Lq, M, L, P, 2) in [0, 1] as (x, y), attention_weights (B, Lq, M, L, P)
    -> (B, Lq, M*D)."""
    b, s, m, d = value.shape
    _, lq, _, n_lvl, p, _ = sampling_locations.shape
    shapes = [(int(h), int(w)) for h, w in spatial_shapes.tolist()]
    if sum(h * w for h, w in shapes) != s or len(shapes) != n_lvl:
        raise ValueError(f"ms_deform_attn: spatial_shapes {shapes} do not match value S={s} and L={n_lvl}")
    maps = [
        v.permute(0, 2, 3, 1).reshape(b * m, d, h, w)  # (B*M, D, H_l, W_l)
        for v, (h, w) in zip(value.split([h * w for h, w in shapes], dim=1), shapes)
    ]
    loc = sampling_locations.permute(0, 2, 1, 3, 4, 5).reshape(b * m, lq, n_lvl, p, 2)
    wts = attention_weights.permute(0, 2, 1, 3, 4).reshape(b * m, lq, n_lvl, p)
    out = sample_levels(maps, loc, wts)  # (B*M, D, Lq)
    return out.view(b, m * d, lq).transpose(1, 2)


def camera_projection(ego2img: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """(B, V, 4, 4) ego -> pixel matrices -> (B, V, 3, 4) ego -> ((u + 0.5) / W, (v + 0.5) / H, 1) times depth: its
    rows map a point to [0, 1] image locations after the division by depth, and flattened they are the pixel-free
    camera description that the camera embedding reads (SparseDrive's normalised projection matrix). The half pixel:
    integer pixel coordinates are pixel centres (the data's convention, data/transforms.py), and grid_sample with
    align_corners=False reads pixel i's centre at (i + 0.5) / W; u / W alone would read half a pixel up-left."""
    h, w = image_hw
    to_unit = ego2img.new_tensor([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]], dtype=torch.float32)
    to_unit = to_unit / ego2img.new_tensor([w, h, 1.0], dtype=torch.float32)[:, None]
    return to_unit @ ego2img[:, :, :3].float()


def project(
    points: torch.Tensor, projection: torch.Tensor, min_depth: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """points (B, P, 3) ego metres, projection (B, V, 3, 4) from `camera_projection` -> locations (B, V, P, 2) in
    [0, 1] (x, y) and valid (B, V, P): in front of the camera by `min_depth` and inside the image. Locations of
    points behind a camera are meaningless (their depth is replaced by 1 only to keep them finite)."""
    cam = torch.einsum("bvij,bpj->bvpi", projection[..., :3], points) + projection[:, :, None, :, 3]  # (B,V,P,3)
    depth = cam[..., 2:]
    in_front = depth > min_depth
    loc = cam[..., :2] / torch.where(in_front, depth, torch.ones_like(depth))
    return loc, in_front[..., 0] & (loc >= 0).all(-1) & (loc <= 1).all(-1)


def project_keypoints(
    keypoints: torch.Tensor, ego2img: torch.Tensor, image_hw: tuple[int, int], min_depth: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """keypoints (B, N, K, 3) ego metres, ego2img (B, V, 4, 4) -> locations (B, V, N, K, 2) in [0, 1] (x, y) and
    valid (B, V, N, K), as `project`."""
    n, k = keypoints.shape[1:3]
    loc, valid = project(keypoints.flatten(1, 2), camera_projection(ego2img, image_hw), min_depth)
    return loc.unflatten(2, (n, k)), valid.unflatten(2, (n, k))


def bilinear_gather(
    rows: torch.Tensor,
    level_shapes: tuple[tuple[int, int], ...],
    level_start: tuple[int, ...],
    image: torch.Tensor,
    loc: torch.Tensor,
    weights: torch.Tensor,
) -> torch.Tensor:
    """Weighted sum over levels of grid_sample(align_corners=False, zeros) at S scattered samples, per head.

    rows (R, C): G images per level flattened channels-last, level l from row level_start[l]; image (S,) long
    index into G; loc (S, 2) in [0, 1] (x, y); weights (S, L, M) per level and head, each head owning C / M
    channels -> (S, C). Corners outside the image get zero weight (zero padding). The forward is one
    `embedding_bag` whose bags are (sample, head) and whose items are every level and corner, with bilinear and
    attention weights fused: no (S, L, C) intermediate. The backward (`_BilinearGather`) is written out: autograd
    of that bag would sort M times more indices than there are corners."""
    return _BilinearGather.apply(rows, loc, weights, image, tuple(level_shapes), tuple(level_start))


def _corners(level_shapes, level_start, image: torch.Tensor, loc: torch.Tensor):
    """-> row (S, L*4) int32 table row of each corner (dy, dx order, clamped to the image), bilinear (S, L, 4)
    weights with the outside corners zeroed, the masked 1-D weights (S, L, 2 axes (x, y), 2 offsets) and
    their derivative w.r.t. the fractional pixel position (same shape)."""
    hw = torch.tensor(level_shapes, dtype=torch.int32, device=loc.device)  # (L, 2) (H_l, W_l)
    size = hw.flip(-1)  # (L, 2) (W_l, H_l)
    px = loc.detach()[:, None] * size.to(loc.dtype) - 0.5  # (S, L, 2) pixel coordinates; pixel centres at integers
    base = px.floor()
    frac = px - base
    pos = base.int()[..., None] + torch.tensor([0, 1], dtype=torch.int32, device=loc.device)  # (S, L, 2, 2)
    inside = (pos >= 0) & (pos < size[..., None])
    axis_w = torch.stack([1 - frac, frac], -1) * inside
    slope = inside * torch.tensor([-1.0, 1.0], dtype=loc.dtype, device=loc.device)  # d axis_w / d frac
    bilinear = (axis_w[:, :, 1, :, None] * axis_w[:, :, 0, None, :]).flatten(2)  # (S, L, 4): y outer, x inner
    x, y = pos.clamp(min=0).minimum(size[..., None] - 1).unbind(2)  # (S, L, 2) each
    start = torch.tensor(level_start, dtype=torch.int32, device=loc.device)
    level_row = start + image.int()[:, None] * (hw[:, 0] * hw[:, 1])  # (S, L) first row of the sample's image
    row = level_row[..., None, None] + y[..., :, None] * size[:, 0, None, None] + x[..., None, :]
    return row.flatten(1), bilinear, axis_w, slope


class _BilinearGather(torch.autograd.Function):
    """`bilinear_gather` with a hand-written backward. It recomputes the per-level samples (S, L, C) with one
    bag per (sample, level) over whole rows, M times fewer indices than the forward's head split; from them
    come the attention weights' gradient, the bilinear weights' one (hence the locations', analytically) and the
    rows' one as a single `embedding_bag` over the corners sorted by row (the transposed gather, CSR-style): a
    row's gradient is the weighted sum of the output gradients of the samples that read it."""

    @staticmethod
    def forward(ctx, rows, loc, weights, image, level_shapes, level_start):
        s, n_lvl, m = weights.shape
        row, bilinear, axis_w, slope = _corners(level_shapes, level_start, image, loc)
        head = torch.arange(m, dtype=torch.int32, device=loc.device)[:, None]
        idx = (row * m)[:, None] + head  # (S, M, L*4) rows of the (R*M, C/M) head-split table
        wgt = bilinear[:, None] * weights.transpose(1, 2)[..., None]  # (S, M, L, 4)
        out = F.embedding_bag(
            idx.view(s * m, n_lvl * 4),
            rows.view(-1, rows.shape[1] // m),
            mode="sum",
            per_sample_weights=wgt.reshape(s * m, n_lvl * 4).to(rows.dtype),  # autocast leaves the table in bf16/fp16
        )
        ctx.save_for_backward(rows, weights, row, bilinear, axis_w, slope)
        ctx.level_shapes = level_shapes
        return out.view(s, rows.shape[1])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        rows, weights, row, bilinear, axis_w, slope = ctx.saved_tensors
        s, n_lvl, m = weights.shape
        r, c = rows.shape
        corner_w = bilinear.view(s * n_lvl, 4).to(rows.dtype).requires_grad_(ctx.needs_input_grad[1])
        with torch.enable_grad():
            sampled = F.embedding_bag(row.view(s * n_lvl, 4), rows.detach(), mode="sum", per_sample_weights=corner_w)
        g = grad_out.reshape(s, 1, m, c // m)
        grad_rows = grad_loc = grad_weights = None
        if ctx.needs_input_grad[2]:
            grad_weights = (sampled.detach().view(s, n_lvl, m, c // m) * g).sum(-1).to(weights.dtype)
        level_grad = (weights.detach()[..., None] * g).view(s * n_lvl, c).to(rows.dtype)  # d loss / d sample
        if ctx.needs_input_grad[1]:
            (grad_w,) = torch.autograd.grad(sampled, corner_w, level_grad)
            grad_w = grad_w.view(s, n_lvl, 2, 2).to(axis_w.dtype)  # (dy, dx)
            grad_x = ((grad_w * axis_w[:, :, 1, :, None]).sum(2) * slope[:, :, 0]).sum(-1)  # (S, L)
            grad_y = ((grad_w * axis_w[:, :, 0, None, :]).sum(3) * slope[:, :, 1]).sum(-1)
            pixels = torch.tensor(ctx.level_shapes, dtype=grad_x.dtype, device=grad_x.device).flip(-1)  # (W_l, H_l)
            grad_loc = (torch.stack([grad_x, grad_y], -1) * pixels).sum(1)
        if ctx.needs_input_grad[0]:
            flat = row.view(-1)
            sorted_row, order = flat.sort(stable=True)
            first = torch.searchsorted(
                sorted_row, torch.arange(r, dtype=flat.dtype, device=flat.device), out_int32=True
            )
            grad_rows = F.embedding_bag(
                (order // 4).int(), level_grad, first, mode="sum", per_sample_weights=corner_w.detach().view(-1)[order]
            )
        return grad_rows, grad_loc, grad_weights, None, None, None


@dataclass(eq=False)
class MultiViewFeatures:
    """A frame's image features and cameras as the spatial attention reads them, built once per frame and reused
    by every block and denoising step: all FPN levels as one channels-last row table (one gather serves every
    level), the normalised projections, and each layer's camera embedding of them (memoised per frame)."""

    rows: torch.Tensor  # (sum_l B*V*H_l*W_l, C)
    level_shapes: tuple[tuple[int, int], ...]  # (H_l, W_l)
    level_start: tuple[int, ...]  # first row of each level
    projection: torch.Tensor  # (B, V, 3, 4), `camera_projection`
    _camera_embeddings: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, features: list[torch.Tensor], ego2img: torch.Tensor, image_hw: tuple[int, int]) -> MultiViewFeatures:
        """features [(B*V, C, H_l, W_l)] finest first, ego2img (B, V, 4, 4) ego -> pixel, image_hw (H, W)."""
        b, v = ego2img.shape[:2]
        if ego2img.shape[2:] != (4, 4) or any(f.dim() != 4 or f.shape[0] != b * v for f in features):
            raise ValueError(
                f"MultiViewFeatures: ego2img must be (B, V, 4, 4) and every feature level (B*V, C, H, W), "
                f"got {tuple(ego2img.shape)} and {[tuple(f.shape) for f in features]}"
            )
        shapes = tuple((f.shape[-2], f.shape[-1]) for f in features)
        sizes = [b * v * h * w for h, w in shapes]
        rows = torch.cat([f.permute(0, 2, 3, 1).reshape(n, -1) for f, n in zip(features, sizes)])
        starts = tuple(int(s) for s in torch.tensor([0] + sizes[:-1]).cumsum(0))
        return cls(rows, shapes, starts, camera_projection(ego2img, image_hw))

    @property
    def batch(self) -> int:
        return self.projection.shape[0]

    @property
    def num_views(self) -> int:
        return self.projection.shape[1]

    @property
    def dim(self) -> int:
        return self.rows.shape[1]

    def camera_embedding(self, embed: nn.Module) -> torch.Tensor:
        """embed((B, V, 12) cameras), computed on the first call per module and reused for this frame; keyed by the
        grad mode too, so that a pass under no_grad (UniTeD.unrolled) does not hand the trained pass a detached one.
        A compiled pass recomputes it (a few fused ops): reading the memo there made torch.compile guard on its
        contents and compile the decoder twice, for a frame's first pass and for the later ones."""
        if torch.compiler.is_compiling():
            return embed(self.projection.flatten(2).to(self.rows.dtype))
        key = (embed, torch.is_grad_enabled())
        if key not in self._camera_embeddings:
            self._camera_embeddings[key] = embed(self.projection.flatten(2).to(self.rows.dtype))
        return self._camera_embeddings[key]


class SpatialDeformableAttention(nn.Module):
    """Projects each query's 3-D keypoints into every view and aggregates multi-view multi-scale features.

    Weights over views x levels x keypoints per head: logits = W(ReLU(q + E(p_k))) + W_c(camera_v), where E
    embeds the keypoint (absolute position and offset to the query's keypoint centroid) so that the layer
    works for any number K of keypoints per task; W_c embeds each view's normalised projection matrix
    (SparseDrive's camera embedding, added linearly as there). Softmax runs over all V*L*K entries and the
    invalid ones (behind the camera / outside the image) are zeroed *after* the softmax, without
    renormalising, as in SparseDrive: a query seen by few keypoints gets a smaller update and a query seen by
    none gets exactly zero instead of NaN. Only valid (view, keypoint) samples are gathered (a keypoint is
    usually inside 1-2 of the V views), which is exact and several times cheaper than dense grid_sample; the
    keypoints of all tasks go through one call, and the samples are sorted by their finest-level pixel so that
    the gather walks the feature table in memory order. There is no value projection (the FPN output already is
    one, as in SparseDrive); the caller adds the residual."""

    def __init__(
        self,
        dim: int = 256,
        num_heads: int = 8,
        num_levels: int = 4,
        num_views: int = 6,
        dropout: float = 0.1,
        position_scale: float = 50.0,
        min_depth: float = 0.1,
    ):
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

    def forward(self, query: torch.Tensor, keypoints: list[torch.Tensor], views: MultiViewFeatures) -> torch.Tensor:
        """query (B, N, C); keypoints: per consecutive group of queries (a task) (B, N_g, K_g, 3) ego metres with
        sum N_g = N; views: the frame's MultiViewFeatures -> (B, N, C)."""
        self._check(query, keypoints, views)
        b, n, c = query.shape
        v, m, n_lvl = views.num_views, self.num_heads, self.num_levels
        points = torch.cat([k.flatten(1, 2) for k in keypoints], 1)  # (B, P, 3)
        per_query = torch.cat([torch.full((k.shape[1],), k.shape[2], device=query.device) for k in keypoints])
        owner = torch.arange(n, device=query.device).repeat_interleave(per_query)  # (P,) query of each point
        point_logits, log_z = self.point_logits(query, keypoints, views)  # (B, P, L, M), (B, N, M)
        loc, valid = project(points, views.projection, self.min_depth)  # (B, V, P, 2), (B, V, P)
        bi, vi, pi = valid.nonzero(as_tuple=True)  # the S valid samples
        image, sample_loc = bi * v + vi, loc[bi, vi, pi]
        order = self._memory_order(image, sample_loc, views.level_shapes[0])
        bi, vi, pi, image, sample_loc = bi[order], vi[order], pi[order], image[order], sample_loc[order]
        query_row = bi * n + owner[pi]
        cam_logits = views.camera_embedding(self.camera_embed).view(b, v, n_lvl, m)
        sample_w = (point_logits[bi, pi] + cam_logits[bi, vi] - log_z.view(b * n, 1, m)[query_row]).exp()  # (S,L,M)
        gathered = bilinear_gather(views.rows, views.level_shapes, views.level_start, image, sample_loc, sample_w)
        # sum views and keypoints per query, in the residual stream's dtype (fp32 under bf16/fp16 autocast)
        out = query.new_zeros(b * n, c).index_add_(0, query_row, gathered.to(query.dtype))
        return self.dropout(self.output_proj(out.view(b, n, c)))

    def point_logits(self, query, keypoints, views) -> tuple[torch.Tensor, torch.Tensor]:
        """-> point logits (B, P, L, M) of every keypoint and the softmax normaliser log Z (B, N, M) over all
        V*L*K (view, level, keypoint) entries of each query. The logits are a sum of a point term and a camera
        term, so log Z = logsumexp_l(lse_k(point) + lse_v(camera)) without the dense (B, V, N, K, L, M) tensor."""
        b = query.shape[0]
        n_lvl, m = self.num_levels, self.num_heads
        logits, point_lse = [], []
        for q, k in zip(query.split([k.shape[1] for k in keypoints], 1), keypoints):
            point = torch.cat([k / self.position_scale, k - k.mean(2, keepdim=True)], -1)  # (B, N_g, K_g, 6)
            hidden = self.point_embed(point)
            hidden += q[:, :, None]  # broadcast per query, no (B, P, C) gather of the queries
            logits.append(self.weights_fc(hidden.relu_()).view(b, -1, k.shape[2], n_lvl, m))
            point_lse.append(logits[-1].logsumexp(2))  # (B, N_g, L, M)
        cam_lse = views.camera_embedding(self.camera_embed).view(b, -1, n_lvl, m).logsumexp(1)  # (B, L, M)
        log_z = (torch.cat(point_lse, 1) + cam_lse[:, None]).logsumexp(2)
        return torch.cat([g.flatten(1, 2) for g in logits], 1), log_z

    @staticmethod
    def _memory_order(image: torch.Tensor, loc: torch.Tensor, finest_hw: tuple[int, int]) -> torch.Tensor:
        """Permutation of the samples by image and finest-level pixel (row-major): neighbouring samples then read
        neighbouring feature rows."""
        h, w = finest_hw
        pixel = (loc.detach() * loc.new_tensor([w, h])).long().clamp(min=0)
        return (image * (h * w) + pixel[:, 1].clamp(max=h - 1) * w + pixel[:, 0].clamp(max=w - 1)).argsort()

    def _check(self, query, keypoints, views: MultiViewFeatures) -> None:
        b, n, c = query.shape
        if (
            c != self.dim
            or any(k.dim() != 4 or k.shape[0] != b or k.shape[-1] != 3 for k in keypoints)
            or sum(k.shape[1] for k in keypoints) != n
        ):
            raise ValueError(
                f"SpatialDeformableAttention: query {tuple(query.shape)} (dim {self.dim}) and keypoints "
                f"{[tuple(k.shape) for k in keypoints]} must be (B, N, C) and groups (B, N_g, K_g, 3) "
                f"with sum N_g = N"
            )
        if (views.batch, views.num_views) != (b, self.num_views):
            raise ValueError(
                f"SpatialDeformableAttention: ego2img must be (B={b}, num_views={self.num_views}, 4, 4), "
                f"got (B={views.batch}, {views.num_views} views)"
            )
        if len(views.level_shapes) != self.num_levels or views.dim != c:
            raise ValueError(
                f"SpatialDeformableAttention: need {self.num_levels} feature levels of shape "
                f"(B*V={b * self.num_views}, C={c}, H, W), got {len(views.level_shapes)} levels of "
                f"C={views.dim}"
            )
