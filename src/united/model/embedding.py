"""Sinusoidal embeddings: DiT/ADM timestep embedding TE(t), the condition MLP C = MLP(TE(t)), and anchor encodings."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """TE(t): (...,) possibly fractional values -> (..., dim) as concat(cos, sin), zero-padded for odd ``dim``.

    Frequencies exp(-ln(max_period) k / half) for k < half, as DiT's ``TimestepEmbedder.timestep_embedding``.
    """
    half = dim // 2
    k = torch.arange(half, device=t.device, dtype=torch.float32)
    freqs = torch.exp(-math.log(max_period) * k / half)  # (half,)
    args = t.to(torch.float32).unsqueeze(-1) * freqs  # (..., half)
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # (..., 2 half)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[..., :1])], dim=-1)
    return emb


class TimestepEmbedder(nn.Module):
    """Condition embedding C_k = MLP(TE(t_k)) (paper TTM section, "Input"; the SiLU MLP of DiT)."""

    def __init__(self, hidden: int, freq_dim: int = 256):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        for layer in (self.mlp[0], self.mlp[2]):  # DiT initialises the timestep MLP with N(0, 0.02)
            nn.init.normal_(layer.weight, std=0.02)
            nn.init.zeros_(layer.bias)

    def forward(self, t: Tensor) -> Tensor:
        """(...,) timesteps -> (..., hidden)."""
        return self.mlp(timestep_embedding(t, self.freq_dim))


def sinusoidal_encode(x: Tensor, num_freqs: int, temperature: float = 10000.0) -> Tensor:
    """(..., D) coordinates in the diffusion space ~[-1, 1] -> (..., D * 2 * num_freqs).

    Per coordinate: [sin(2 pi x / T^(k / F)), cos(...)] for k < F (the DAB-DETR / DiffusionDrive sine embedding,
    written with a contiguous sin block then cos block per coordinate).
    """
    k = torch.arange(num_freqs, device=x.device, dtype=torch.float32)
    freqs = 2 * math.pi / temperature ** (k / num_freqs)  # (F,)
    args = x.to(torch.float32).unsqueeze(-1) * freqs  # (..., D, F)
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)  # (..., D, 2F)
    return emb.flatten(-2)
