"""Invertible per-task min-max maps between metric anchors and the diffusion space ~[-1, 1].

Each coordinate uses u = 2 (x - lo) / (hi - lo) - 1, so [lo, hi] maps onto [-1, 1] (DiffusionDrive's
``norm_odo``). Ranges are (x_min, x_max, y_min, y_max) in the ego frame (x forward, y left), metres.

Agent anchors are SparseDrive's 11-d layout ``x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy, vz``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

# index constants of the 11-d agent anchor (SparseDrive box3d.py order: w before l)
X, Y, Z, LOG_W, LOG_L, LOG_H, SIN_YAW, COS_YAW, VX, VY, VZ = range(11)
AGENT_DIM = 11
MIN_SIZE = 1e-3  # metres; padded GT boxes have zero size and would give log(0) = -inf


def encode_box(boxes7: Tensor, velocity2: Tensor) -> Tensor:
    """(..., 7) ``x, y, z, l, w, h, yaw`` + (..., 2) ``vx, vy`` -> (..., 11) metric anchor (vz = 0)."""
    if boxes7.shape[-1] != 7 or velocity2.shape[-1] != 2:
        raise ValueError(
            f"encode_box expects boxes (..., 7) and velocity (..., 2), got {tuple(boxes7.shape)}, "
            f"{tuple(velocity2.shape)}"
        )
    if (boxes7[..., 3:6] < 0).any():
        raise ValueError("encode_box: box sizes l, w, h must be non-negative")
    log_wlh = boxes7[..., [4, 3, 5]].clamp(min=MIN_SIZE).log()
    yaw = boxes7[..., 6:7]
    vz = torch.zeros_like(velocity2[..., :1])
    return torch.cat([boxes7[..., :3], log_wlh, yaw.sin(), yaw.cos(), velocity2, vz], dim=-1)


def decode_box(box11: Tensor) -> tuple[Tensor, Tensor]:
    """(..., 11) metric anchor -> (..., 7) ``x, y, z, l, w, h, yaw`` with yaw in [-pi, pi], and (..., 2) velocity."""
    if box11.shape[-1] != AGENT_DIM:
        raise ValueError(f"decode_box expects (..., {AGENT_DIM}) anchors, got {tuple(box11.shape)}")
    wlh = box11[..., LOG_W : LOG_H + 1].exp()
    yaw = torch.atan2(box11[..., SIN_YAW], box11[..., COS_YAW]).unsqueeze(-1)
    boxes7 = torch.cat([box11[..., :3], wlh[..., [1, 0, 2]], yaw], dim=-1)
    return boxes7, box11[..., VX : VY + 1]


def _check_range(name: str, lo: float, hi: float) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"AnchorNormalizer: {name} needs finite lo < hi, got ({lo}, {hi})")


def _xy_bounds(name: str, rng: tuple[float, float, float, float]) -> tuple[list[float], list[float]]:
    if len(rng) != 4:
        raise ValueError(f"AnchorNormalizer: {name} must be (x_min, x_max, y_min, y_max), got {rng}")
    _check_range(f"{name} x", rng[0], rng[1])
    _check_range(f"{name} y", rng[2], rng[3])
    return [rng[0], rng[2]], [rng[1], rng[3]]


class AnchorNormalizer(nn.Module):
    """Metric <-> diffusion-space maps for agent boxes, map polylines, plan waypoints and the ego path.

    The ranges live in conf/model/net/paper.yaml (``normalizer``, each with its source): agents span ``bev_range``
    in x, y, ``z_range``, log sizes over ``size_range`` (metres) and |v| <= ``vel_max`` m/s, sin/cos unchanged;
    ``map_range``, ``plan_range`` and ``path_range`` span the map polylines, the plan waypoints and the ego path.
    """

    SPACES = ("agent", "map", "plan", "path")  # a task diffuses in one of them (TaskSpec.space)

    def __init__(
        self,
        bev_range: tuple[float, float, float, float],
        z_range: tuple[float, float],
        size_range: tuple[float, float],
        vel_max: float,
        map_range: tuple[float, float, float, float],
        plan_range: tuple[float, float, float, float],
        path_range: tuple[float, float, float, float],
    ):
        super().__init__()
        bev_lo, bev_hi = _xy_bounds("bev_range", bev_range)
        _check_range("z_range", *z_range)
        _check_range("size_range", *size_range)
        if size_range[0] <= 0:
            raise ValueError(
                f"AnchorNormalizer: size_range needs positive sizes (their logs are diffused), got {size_range}"
            )
        log_size = (math.log(size_range[0]), math.log(size_range[1]))
        _check_range("vel_max", -vel_max, vel_max)
        agent_lo = bev_lo + [z_range[0]] + [log_size[0]] * 3 + [-1.0, -1.0] + [-vel_max] * 3
        agent_hi = bev_hi + [z_range[1]] + [log_size[1]] * 3 + [1.0, 1.0] + [vel_max] * 3
        self._register("agent", agent_lo, agent_hi)
        self._register("map", *_xy_bounds("map_range", map_range))
        self._register("plan", *_xy_bounds("plan_range", plan_range))
        self._register("path", *_xy_bounds("path_range", path_range))

    def _register(self, space: str, lo: list[float], hi: list[float]) -> None:
        # persistent=False: the ranges come from the constructor (config), not from checkpoints
        self.register_buffer(f"{space}_lo", torch.tensor(lo, dtype=torch.float64), persistent=False)
        self.register_buffer(f"{space}_hi", torch.tensor(hi, dtype=torch.float64), persistent=False)

    def _bounds(self, space: str, x: Tensor, op: str) -> tuple[Tensor, Tensor]:
        if space not in self.SPACES:
            raise ValueError(f"AnchorNormalizer.{op}: unknown space {space!r}; choose one of {self.SPACES}")
        lo, hi = getattr(self, f"{space}_lo"), getattr(self, f"{space}_hi")
        if x.shape[-1] != lo.shape[0]:
            raise ValueError(f"AnchorNormalizer.{op}({space!r}): last dim must be {lo.shape[0]}, got {tuple(x.shape)}")
        return lo.to(x.dtype), hi.to(x.dtype)  # constants kept in float64 so -1.2 stays exact for float64 inputs

    def encode(self, x: Tensor, space: str) -> Tensor:
        """Metric -> diffusion ``space`` (one of SPACES): [lo, hi] -> [-1, 1] per coordinate."""
        lo, hi = self._bounds(space, x, "encode")
        return 2.0 * (x - lo) / (hi - lo) - 1.0

    def decode(self, u: Tensor, space: str) -> Tensor:
        """Diffusion ``space`` -> metric; the exact inverse of ``encode``."""
        lo, hi = self._bounds(space, u, "decode")
        return (u + 1.0) * (hi - lo) / 2.0 + lo
