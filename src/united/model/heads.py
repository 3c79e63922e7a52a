"""Task heads applied after every decoder block; each refines its task's anchor (iterative refinement) in the
diffusion space: anchors come in and go out normalised (the decoder maps them to and from metres)."""

from __future__ import annotations

import math

import torch
from torch import nn

from united.model.blocks import mlp


def bias_init_with_prob(prior_prob: float) -> float:
    """Classification bias so that sigmoid(bias) = prior_prob at initialisation (focal-loss practice)."""
    return -math.log((1 - prior_prob) / prior_prob)


class ClassBranch(nn.Module):
    """Query (B, N, C) -> logits (B, N, K), bias initialised to a 1% prior (RetinaNet/SparseDrive)."""

    def __init__(self, dim: int, num_classes: int):
        super().__init__()
        self.net = mlp(dim, dim, num_classes)
        nn.init.constant_(self.net[-1].bias, bias_init_with_prob(0.01))

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.net(q)


class DetectionHead(nn.Module):
    """Agent head: class logits, a residual refinement of the normalised 11-d box anchor, and quality (centerness,
    yawness)."""

    def __init__(self, dim: int, num_classes: int, box_dim: int = 11):
        super().__init__()
        self.cls = ClassBranch(dim, num_classes)
        self.reg = mlp(dim, dim, box_dim)
        self.quality = mlp(dim, dim, 2)

    def forward(self, q: torch.Tensor, pos: torch.Tensor, anchor: torch.Tensor) -> dict[str, torch.Tensor]:
        """q, pos (B, N, C); anchor (B, N, 11) normalised -> logits (B, N, K), anchor (B, N, 11), quality
        (B, N, 2)."""
        qp = (
            q + pos
        )  # the regression branches see the anchor embedding, the class branch only the feature (SparseDrive)
        return {"logits": self.cls(q), "anchor": anchor + self.reg(qp), "quality": self.quality(qp)}


class MotionHead(nn.Module):
    """Motion on agent queries: query + mode embedding -> `num_modes` x `horizon` (x, y) offsets from the agent's
    centre and a logit per mode."""

    def __init__(self, dim: int, num_modes: int = 6, horizon: int = 12):
        super().__init__()
        self.mode_embed = nn.Embedding(num_modes, dim)
        self.reg = mlp(dim, dim, horizon * 2)
        self.cls = ClassBranch(dim, 1)
        self.horizon = horizon

    def forward(self, q: torch.Tensor, agent_anchor: torch.Tensor) -> dict[str, torch.Tensor]:
        """q (B, N, C); agent_anchor (B, N, 11) -> trajs (B, N, M, horizon, 2) absolute, logits (B, N, M).

        The box is detached, as SparseDrive's ``get_motion_anchor`` (motion_planning_head.py) detaches the detection
        prediction it places the motion anchors at: the motion loss trains the offsets, not the detected centre."""
        mq = q[:, :, None] + self.mode_embed.weight  # (B, N, M, C)
        offsets = self.reg(mq).unflatten(-1, (self.horizon, 2))  # (B, N, M, horizon, 2)
        centre = agent_anchor.detach()[:, :, None, None, :2]
        return {"trajs": centre + offsets, "logits": self.cls(mq).squeeze(-1)}


class PointSetHead(nn.Module):
    """Map or planning head: class/score logits and a residual refinement of the normalised (P, 2) point set."""

    def __init__(self, dim: int, num_classes: int, num_points: int):
        super().__init__()
        self.cls = ClassBranch(dim, num_classes)
        self.reg = mlp(dim, dim, num_points * 2)

    def forward(self, q: torch.Tensor, pos: torch.Tensor, anchor: torch.Tensor) -> dict[str, torch.Tensor]:
        """q, pos (B, N, C); anchor (B, N, P, 2) normalised -> logits (B, N, K), anchor (B, N, P, 2)."""
        delta = self.reg(q + pos).unflatten(-1, anchor.shape[-2:])
        return {"logits": self.cls(q), "anchor": anchor + delta}
