"""Image backbone (timm, features_only) + FPN neck giving the multi-scale features F of every view."""

from __future__ import annotations

import timm
import torch
import torch.nn.functional as F
from torch import nn


class FPN(nn.Module):
    """Lateral 1x1 convs, nearest top-down pathway, 3x3 output convs; extra levels by stride-2 3x3 convs."""

    def __init__(self, in_channels: list[int], out_dim: int, num_levels: int):
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_dim, 1) for c in in_channels)
        self.output = nn.ModuleList(nn.Conv2d(out_dim, out_dim, 3, padding=1) for _ in in_channels)
        # Levels beyond the backbone stages (RetinaNet P6-style) come from the coarsest FPN output.
        self.extra = nn.ModuleList(nn.Conv2d(out_dim, out_dim, 3, stride=2, padding=1)
                                   for _ in range(num_levels - len(in_channels)))

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        laterals = [conv(f) for conv, f in zip(self.lateral, feats)]
        for i in range(len(laterals) - 1, 0, -1):  # coarse -> fine
            laterals[i - 1] = laterals[i - 1] + F.interpolate(laterals[i], size=laterals[i - 1].shape[-2:],
                                                              mode="nearest")
        outs = [conv(x) for conv, x in zip(self.output, laterals)]
        for conv in self.extra:
            outs.append(conv(outs[-1]))
        return outs


class ImageBackbone(nn.Module):
    """timm CNN + FPN. forward(img (N, 3, H, W)) -> `num_levels` maps (N, out_dim, H_l, W_l), finest first.

    With the default out_indices (1, 2, 3, 4) a ResNet gives strides 4, 8, 16, 32. If `num_levels` is smaller
    than len(out_indices) only the coarsest `num_levels` stages are used (cheapest FPN); if larger, extra
    stride-2 levels are appended. `pretrained` defaults to False because the machines have no internet."""

    def __init__(self, name: str = "resnet34", pretrained: bool = False, out_indices=(1, 2, 3, 4),
                 out_dim: int = 256, num_levels: int = 4):
        super().__init__()
        if num_levels < 1 or not out_indices:
            raise ValueError(f"ImageBackbone: need num_levels >= 1 and non-empty out_indices, got "
                             f"num_levels={num_levels}, out_indices={out_indices}")
        indices = tuple(out_indices)[-num_levels:]
        self.body = timm.create_model(name, features_only=True, pretrained=pretrained, out_indices=indices)
        self.neck = FPN(self.body.feature_info.channels(), out_dim, num_levels)
        self.out_dim = out_dim
        self.num_levels = num_levels
        reductions = self.body.feature_info.reduction()
        self.strides = reductions + [reductions[-1] * 2 ** (i + 1) for i in range(num_levels - len(indices))]

    def forward(self, img: torch.Tensor) -> list[torch.Tensor]:
        if img.dim() != 4 or img.shape[1] != 3:
            raise ValueError(f"ImageBackbone.forward: img must be (N, 3, H, W), got {tuple(img.shape)}")
        # channels_last lets SpatialDeformableAttention gather pixel rows without a layout copy.
        return [f.contiguous(memory_format=torch.channels_last) for f in self.neck(self.body(img))]
