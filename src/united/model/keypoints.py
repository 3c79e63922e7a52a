"""3-D keypoints (ego frame, metres) at which each task query samples the images.

Agents: 7 fixed box keypoints (centre and +-0.45 of the size along each box axis, SparseDrive) plus learnable
ones; map: every polyline point, moved by learnable 2-D offsets and lifted to a few heights; plan: the same
for the waypoints. Learnable parts are predicted from the query: box fractions lie in (-0.5, 0.5) of the size
(inside the box), polyline offsets are zero-initialised so they start on the anchor points.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

# Fractions of (l, w, h) in the box frame (x along the heading, y left, z up).
FIXED_BOX_FRACTIONS = (
    (0.0, 0.0, 0.0),
    (0.45, 0.0, 0.0),
    (-0.45, 0.0, 0.0),
    (0.0, 0.45, 0.0),
    (0.0, -0.45, 0.0),
    (0.0, 0.0, 0.45),
    (0.0, 0.0, -0.45),
)


def box_keypoints(boxes7: torch.Tensor, learned: torch.Tensor | None = None) -> torch.Tensor:
    """boxes7 (B, N, 7) x, y, z, l, w, h, yaw; learned (..., K_l, 3) fractions of (l, w, h) broadcastable to
    (B, N, K_l, 3) -> (B, N, 7 + K_l, 3). The yaw is used directly (no sin/cos slots, so no Sparse4D swap)."""
    if boxes7.shape[-1] != 7:
        raise ValueError(f"box_keypoints: boxes7 must end in 7 (x, y, z, l, w, h, yaw), got {tuple(boxes7.shape)}")
    frac = boxes7.new_tensor(FIXED_BOX_FRACTIONS).expand(*boxes7.shape[:-1], -1, -1)  # (B, N, 7, 3)
    if learned is not None:
        frac = torch.cat([frac, learned.expand(*boxes7.shape[:-1], -1, -1)], -2)
    local = frac * boxes7[..., None, 3:6]  # (B, N, K, 3) metres in the box frame
    cos, sin = boxes7[..., 6:7].cos(), boxes7[..., 6:7].sin()  # (B, N, 1)
    x = local[..., 0] * cos - local[..., 1] * sin
    y = local[..., 0] * sin + local[..., 1] * cos
    return torch.stack([x, y, local[..., 2]], -1) + boxes7[..., None, :3]


def polyline_keypoints(points: torch.Tensor, heights: Sequence[float] | torch.Tensor) -> torch.Tensor:
    """points (B, N, P, 2), heights (H,) metres -> (B, N, P*H, 3), point-major (all heights of point 0 first)."""
    z = torch.as_tensor(heights, dtype=points.dtype, device=points.device)
    xy = points[..., None, :].expand(*points.shape[:-1], len(z), 2)  # (B, N, P, H, 2)
    lifted = torch.cat([xy, z[:, None].expand_as(xy[..., :1])], -1)  # (B, N, P, H, 3)
    return lifted.flatten(-3, -2)


class PolylineKeypoints(nn.Module):
    """Keypoints of a polyline query: each of the P points plus `num_offsets` learned 2-D offsets
    (tanh-bounded by `max_offset` metres so they stay local), lifted to `heights` -> (B, N, P*(1+O)*H, 3)."""

    def __init__(self, dim: int, num_points: int, num_offsets: int, heights: Sequence[float], max_offset: float):
        super().__init__()
        self.num_points, self.num_offsets, self.max_offset = num_points, num_offsets, max_offset
        self.heights = tuple(heights)
        self.offset_fc = nn.Linear(dim, num_points * num_offsets * 2) if num_offsets else None
        if self.offset_fc is not None:
            nn.init.zeros_(self.offset_fc.weight)
            nn.init.zeros_(self.offset_fc.bias)

    @property
    def num_keypoints(self) -> int:
        return self.num_points * (1 + self.num_offsets) * len(self.heights)

    def forward(self, points: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        """points (B, N, P, 2), query (B, N, C) -> (B, N, K, 3)."""
        if points.shape[-2:] != (self.num_points, 2):
            raise ValueError(
                f"PolylineKeypoints: points must be (B, N, {self.num_points}, 2), got {tuple(points.shape)}"
            )
        xy = points[..., None, :]  # (B, N, P, 1, 2)
        if self.offset_fc is not None:
            offsets = self.max_offset * torch.tanh(self.offset_fc(query))  # (B, N, P*O*2)
            offsets = offsets.view(*points.shape[:-1], self.num_offsets, 2)
            xy = torch.cat([xy, xy + offsets], -2)  # (B, N, P, 1+O, 2)
        return polyline_keypoints(xy.flatten(-3, -2), self.heights)


class BoxKeypoints(nn.Module):
    """7 fixed + `num_learnable` box keypoints; learned fractions = sigmoid(Linear(q)) - 0.5 (SparseDrive)."""

    def __init__(self, dim: int, num_learnable: int):
        super().__init__()
        self.num_learnable = num_learnable
        self.fraction_fc = nn.Linear(dim, num_learnable * 3) if num_learnable else None

    @property
    def num_keypoints(self) -> int:
        return len(FIXED_BOX_FRACTIONS) + self.num_learnable

    def forward(self, boxes7: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        """boxes7 (B, N, 7), query (B, N, C) -> (B, N, 7 + K_l, 3)."""
        learned = None
        if self.fraction_fc is not None:
            learned = torch.sigmoid(self.fraction_fc(query)).view(*query.shape[:-1], self.num_learnable, 3) - 0.5
        return box_keypoints(boxes7, learned)
