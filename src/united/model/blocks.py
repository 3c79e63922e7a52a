"""adaLN-Zero building blocks of the Unified Diffusion Decoder (DiT style, Conditional Modulation of the paper).

DiT's per-sublayer shift/scale/gate with zero init (DiT models.py, ``DiTBlock``) rather than DiffusionDrive's single
ungated x(1+s)+b, because the paper governs *every* interaction layer with Conditional Modulation. All queries of a
task share its condition C_k, so the modulation is computed once per task and indexed per query.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """AdaLN (DiT's modulate): x (B, N, C) with shift / scale broadcastable to it."""
    return x * (1 + scale) + shift


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """Linear-ReLU-LayerNorm-Linear, the small MLP used by embeddings and heads (SparseDrive linear_relu_ln)."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.LayerNorm(hidden), nn.Linear(hidden, out_dim)
    )


class Tokens(NamedTuple):
    """Key/value tokens for a cross-attention: features (B, M, C), positional embedding (B, M, C), valid (B, M)."""

    feat: torch.Tensor
    pos: torch.Tensor
    valid: torch.Tensor


class Attention(nn.Module):
    """Multi-head attention on F.scaled_dot_product_attention, with nn.MultiheadAttention's packed q/k/v projection
    (`qkv` = its in_proj, `proj` = its out_proj) and initialisation; valid (B, M) masks padded keys, and a row
    without any valid key returns 0 instead of NaN."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"Attention: dim={dim} must be divisible by num_heads={num_heads}")
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.qkv.weight)  # nn.MultiheadAttention._reset_parameters
        nn.init.zeros_(self.qkv.bias)
        nn.init.zeros_(self.proj.bias)

    def forward(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor, valid: torch.Tensor | None = None
    ) -> torch.Tensor:
        """query (B, N, C), key / value (B, M, C) -> (B, N, C); a key passed as the query itself is projected
        together with it (one matmul)."""
        c = query.shape[-1]
        w, b = self.qkv.weight, self.qkv.bias
        if key is query:
            q, k = F.linear(query, w[: 2 * c], b[: 2 * c]).chunk(2, dim=-1)
        else:
            q, k = F.linear(query, w[:c], b[:c]), F.linear(key, w[c : 2 * c], b[c : 2 * c])
        v = F.linear(value, w[2 * c :], b[2 * c :])
        q, k, v = (t.unflatten(-1, (self.num_heads, -1)).transpose(1, 2) for t in (q, k, v))  # (B, heads, ., D)
        mask, has_key = None, None
        if valid is not None:
            has_key = valid.any(dim=1)  # (B,)
            mask = (valid | ~has_key[:, None])[:, None, None]  # unmask empty rows, zero them below
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask).transpose(1, 2).flatten(2)
        out = self.proj(out)
        return out if has_key is None else out * has_key[:, None, None]


class DecoderBlock(nn.Module):
    """One decoder block: [temporal cross-attn] -> unified self-attn -> spatial deformable attn -> FFN, each
    sublayer as x + gate * f(modulate(LN(x), shift, scale)) with (shift, scale, gate) from the condition C_k.

    Sublayers are named as DiT / PixArt name them: `cross_attn` (temporal, over the memory), `attn`, `spatial_attn`
    (given: called as spatial_attn(h, *spatial)), `mlp`; `adaLN_modulation` maps C_k to their shift/scale/gate."""

    def __init__(self, dim: int, num_heads: int, spatial_attn: nn.Module, temporal: bool, ffn_ratio: float = 4.0):
        super().__init__()
        self.cross_attn = Attention(dim, num_heads) if temporal else None
        self.attn = Attention(dim, num_heads)
        self.spatial_attn = spatial_attn
        hidden = int(dim * ffn_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, dim))
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.sublayers = ("cross_attn",) * temporal + ("attn", "spatial_attn", "mlp")
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * len(self.sublayers) * dim))

    def forward(
        self,
        x: torch.Tensor,
        c: torch.Tensor,
        task_index: torch.Tensor,
        pos: torch.Tensor,
        spatial: tuple = (),
        memory: Tokens | None = None,
        context: Tokens | None = None,
    ) -> torch.Tensor:
        """x, pos (B, N, C); c (B, T, C) one condition per task and task_index (N,) the task of every query;
        spatial: the spatial sublayer's extra arguments; memory: TTM-aligned history tokens (the temporal sublayer
        is skipped when None); context: extra self-attention keys (separate layout)."""
        mod = self.modulation(c, task_index)
        if self.cross_attn is not None and memory is not None:
            h, gate = self._modulated(x, mod["cross_attn"])
            x = x + gate * self.cross_attn(h + pos, memory.feat + memory.pos, memory.feat, memory.valid)
        h, gate = self._modulated(x, mod["attn"])
        x = x + gate * self._self_attention(h, pos, context)
        h, gate = self._modulated(x, mod["spatial_attn"])
        x = x + gate * self.spatial_attn(h, *spatial)
        h, gate = self._modulated(x, mod["mlp"])
        return x + gate * self.mlp(h)

    def modulation(self, c: torch.Tensor, task_index: torch.Tensor) -> dict[str, torch.Tensor]:
        """sublayer -> (B, N, 3, C) shift / scale / gate: one Linear per task condition, indexed per query."""
        per_task = self.adaLN_modulation(c).unflatten(-1, (len(self.sublayers), 3, -1))  # (B, T, S, 3, C)
        per_query = per_task.index_select(1, task_index)  # (B, N, S, 3, C)
        return dict(zip(self.sublayers, per_query.unbind(2)))

    def _modulated(self, x: torch.Tensor, mod: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shift, scale, gate = mod.unbind(2)
        return modulate(self.norm(x), shift, scale), gate

    def _self_attention(self, h: torch.Tensor, pos: torch.Tensor, context: Tokens | None) -> torch.Tensor:
        """All-to-all self-attention over every task query (plus the context tokens if given)."""
        q = h + pos
        if context is None:
            return self.attn(q, q, h)
        k = torch.cat([q, context.feat + context.pos], dim=1)
        v = torch.cat([h, context.feat], dim=1)
        valid = torch.cat([torch.ones_like(h[..., 0], dtype=torch.bool), context.valid], dim=1)
        return self.attn(q, k, v, valid)
