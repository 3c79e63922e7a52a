"""adaLN-Zero building blocks of the Unified Diffusion Decoder (DiT style, Conditional Modulation of the paper).

Choice (model.md §12): DiT's per-sublayer shift/scale/gate with zero init rather than DiffusionDrive's single
ungated x(1+s)+b, because the paper governs *every* interaction layer with Conditional Modulation.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch
from torch import nn


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """AdaLN: x (B, N, C) with per-token shift/scale (B, N, C)."""
    return x * (1 + scale) + shift


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """Linear-ReLU-LayerNorm-Linear, the small MLP used by embeddings and heads (SparseDrive linear_relu_ln)."""
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.LayerNorm(hidden),
                         nn.Linear(hidden, out_dim))


class Tokens(NamedTuple):
    """Key/value tokens for a cross-attention: features (B, M, C), positional embedding (B, M, C), valid (B, M)."""

    feat: torch.Tensor
    pos: torch.Tensor
    valid: torch.Tensor


def masked_attention(attn: nn.MultiheadAttention, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                     valid: torch.Tensor) -> torch.Tensor:
    """MHA with a key padding mask; rows without any valid key return 0 instead of NaN."""
    has_key = valid.any(dim=1)                                          # (B,)
    pad = ~(valid | ~has_key[:, None])                                  # unmask empty rows, zero them below
    out = attn(q, k, v, key_padding_mask=pad, need_weights=False)[0]    # (B, N, C)
    return out * has_key[:, None, None]


class DecoderBlock(nn.Module):
    """One decoder block: [temporal cross-attn] -> unified self-attn -> spatial deformable attn -> FFN, each
    sublayer as x + gate * f(modulate(LN(x), shift, scale)) with (shift, scale, gate) from the condition C_k."""

    def __init__(self, dim: int, num_heads: int, spatial_attn: nn.Module, temporal: bool, ffn_ratio: float = 4.0):
        super().__init__()
        self.temporal_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True) if temporal else None
        self.self_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.spatial_attn = spatial_attn
        hidden = int(dim * ffn_ratio)
        self.ffn = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, dim))
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.num_sublayers = 4 if temporal else 3
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * self.num_sublayers * dim))

    def forward(self, x: torch.Tensor, c: torch.Tensor, pos: torch.Tensor,
                sample: Callable[[torch.Tensor], torch.Tensor],
                memory: Tokens | None = None, context: Tokens | None = None) -> torch.Tensor:
        """x, c, pos (B, N, C); `sample` maps modulated queries to spatial features (B, N, C);
        memory: TTM-aligned history tokens (skipped when None); context: extra self-attention keys (separate layout)."""
        c_mod = self.adaLN_modulation(c).chunk(3 * self.num_sublayers, dim=-1)
        i = 0
        if self.temporal_attn is not None:
            if memory is not None:
                x = self._residual(x, c_mod, 0, lambda h: self._temporal(h, pos, memory))
            i = 1
        x = self._residual(x, c_mod, i, lambda h: self._unified(h, pos, context))
        x = self._residual(x, c_mod, i + 1, sample)
        return self._residual(x, c_mod, i + 2, self.ffn)

    def _residual(self, x, c_mod, i, f):
        shift, scale, gate = c_mod[3 * i:3 * i + 3]
        return x + gate * f(modulate(self.norm(x), shift, scale))

    def _temporal(self, h, pos, memory: Tokens):
        return masked_attention(self.temporal_attn, h + pos, memory.feat + memory.pos, memory.feat, memory.valid)

    def _unified(self, h, pos, context: Tokens | None):
        """All-to-all self-attention over every task query (plus the context tokens if given)."""
        q, v = h + pos, h
        if context is None:
            return self.self_attn(q, q, v, need_weights=False)[0]
        k = torch.cat([q, context.feat + context.pos], dim=1)
        v = torch.cat([v, context.feat], dim=1)
        valid = torch.cat([torch.ones_like(h[..., 0], dtype=torch.bool), context.valid], dim=1)
        return masked_attention(self.self_attn, q, k, v, valid)

    def initialize_weights(self) -> None:
        """adaLN-Zero: the gates start at 0 so the block is the identity at initialisation."""
        nn.init.constant_(self.adaLN_modulation[-1].weight, 0)
        nn.init.constant_(self.adaLN_modulation[-1].bias, 0)
