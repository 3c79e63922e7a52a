"""Image backbone (timm, features_only) + FPN neck giving the multi-scale features F of every view."""

from __future__ import annotations

import socket
from pathlib import Path
from urllib.parse import urlparse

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
        self.extra = nn.ModuleList(
            nn.Conv2d(out_dim, out_dim, 3, stride=2, padding=1) for _ in range(num_levels - len(in_channels))
        )

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        laterals = [conv(f) for conv, f in zip(self.lateral, feats)]
        for i in range(len(laterals) - 1, 0, -1):  # coarse -> fine
            laterals[i - 1] = laterals[i - 1] + F.interpolate(
                laterals[i], size=laterals[i - 1].shape[-2:], mode="nearest"
            )
        outs = [conv(x) for conv, x in zip(self.output, laterals)]
        for conv in self.extra:
            outs.append(conv(outs[-1]))
        return outs


class PretrainedWeightsError(RuntimeError):
    """ImageNet weights were asked for and cannot be had (no connection, no such file, a file of another net)."""


WEIGHT_SUFFIXES = (".safetensors", ".pth", ".pt", ".bin")


def _hint(name: str) -> str:
    return (
        f"point at a local weights file with backbone.pretrained=/path/to/{name}.safetensors (or .pth: a timm "
        f"or torchvision state dict of {name}), or train from scratch with backbone.pretrained=false"
    )


def imagenet_overlay(name: str) -> dict:
    """timm ``pretrained_cfg_overlay`` for timm's default ImageNet weights of ``name``: the hub cache when they are
    there, else a download; PretrainedWeightsError at once when the hub cannot be reached."""
    from huggingface_hub import constants, try_to_load_from_cache

    repo = timm.models.get_pretrained_cfg(name).hf_hub_id
    cached = [
        c
        for c in (try_to_load_from_cache(repo, f) for f in ("model.safetensors", "pytorch_model.bin"))
        if isinstance(c, str)
    ]
    if cached:
        return {"file": cached[0]}
    try:  # one name lookup instead of the hub client's minute of retries when offline
        socket.getaddrinfo(urlparse(constants.ENDPOINT).hostname, 443)
    except OSError as e:
        raise PretrainedWeightsError(
            f"backbone.pretrained=true: timm's ImageNet weights of {name} ({repo}) are not "
            f"cached and cannot be downloaded ({e}); {_hint(name)}"
        ) from e
    return {}


def load_weights_file(body: nn.Module, path: str, name: str) -> None:
    """Load a local state dict into the feature body: safetensors, or torch.load with weights_only=True. Every
    tensor of the body must be in the file (a classifier head there is ignored)."""
    file = Path(path)
    if not file.is_file() or not file.name.endswith(WEIGHT_SUFFIXES):
        raise PretrainedWeightsError(
            f"backbone.pretrained={path}: no such weights file ({', '.join(WEIGHT_SUFFIXES)}); {_hint(name)}"
        )
    if file.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(file))
    else:
        state = torch.load(file, map_location="cpu", weights_only=True)
        state = state.get("state_dict", state)  # training checkpoints nest it
    try:
        missing, _ = body.load_state_dict(state, strict=False)
    except RuntimeError as e:  # shape mismatches
        raise PretrainedWeightsError(f"backbone.pretrained={path}: not a {name} state dict ({e}); {_hint(name)}") from e
    if missing:
        raise PretrainedWeightsError(
            f"backbone.pretrained={path}: not a {name} state dict, {len(missing)} tensors "
            f"missing (first: {', '.join(missing[:3])}); {_hint(name)}"
        )


class ImageBackbone(nn.Module):
    """timm CNN + FPN. forward(img (N, 3, H, W)) -> `num_levels` maps (N, out_dim, H_l, W_l), finest first.

    With the default out_indices (1, 2, 3, 4) a ResNet gives strides 4, 8, 16, 32. If `num_levels` is smaller
    than len(out_indices) only the coarsest `num_levels` stages are used (cheapest FPN); if larger, extra
    stride-2 levels are appended. `pretrained`: False (from scratch, the CPU default), True (timm's ImageNet
    weights, see ``imagenet_overlay``) or the path of a local weights file (``load_weights_file``)."""

    def __init__(
        self,
        name: str,
        out_dim: int,
        num_levels: int,
        pretrained: bool | str = False,
        out_indices=(1, 2, 3, 4),
    ):
        super().__init__()
        if num_levels < 1 or not out_indices:
            raise ValueError(
                f"ImageBackbone: need num_levels >= 1 and non-empty out_indices, got "
                f"num_levels={num_levels}, out_indices={out_indices}"
            )
        indices = tuple(out_indices)[-num_levels:]
        hub = pretrained is True
        overlay = imagenet_overlay(name) if hub else None
        try:
            self.body = timm.create_model(
                name, features_only=True, pretrained=hub, pretrained_cfg_overlay=overlay, out_indices=indices
            )
        except OSError as e:  # the hub client's errors
            raise PretrainedWeightsError(f"backbone.pretrained=true: {e}; {_hint(name)}") from e
        if pretrained not in (True, False, None):
            load_weights_file(self.body, str(pretrained), name)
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
