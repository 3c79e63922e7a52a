"""Unified Diffusion Decoder: L adaLN-Zero blocks over the joint agent + map + planning query set, with task
heads after every block that refine the anchors (iterative refinement, detached between blocks)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from united.model.blocks import DecoderBlock, Tokens, mlp
from united.model.deform_attn import MultiViewFeatures, SpatialDeformableAttention
from united.model.embedding import sinusoidal_encode
from united.model.heads import MotionHead
from united.model.normalize import AnchorNormalizer, decode_box
from united.model.tasks import TASKS


class AnchorEmbedding(nn.Module):
    """Sinusoidal encoding of the normalised anchor (flattened) + MLP into the shared latent C."""

    def __init__(self, anchor_dim: int, dim: int, num_freqs: int):
        super().__init__()
        self.num_freqs = num_freqs
        self.net = mlp(anchor_dim * 2 * num_freqs, dim, dim)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """u (B, N, D) in the diffusion space -> (B, N, C)."""
        return self.net(sinusoidal_encode(u, self.num_freqs))


@dataclass
class DecoderInputs:
    """One pass of the decoder.

    anchors: task -> metric (B, N_t, ...) noisy (or clean) anchors, in the order of the query set; cond: task ->
    C_k (B, C); views: the frame's features and cameras (`MultiViewFeatures.build`, once per frame); query_extra:
    task -> (B, N_t or 1, C) added to the initial queries (command / ego status for planning); memory: TTM-aligned
    history tokens; context: extra self-attention keys (separate layout); references: task -> metric anchors the
    first block's heads refine (default: `anchors`; later blocks refine the previous block's output)."""

    anchors: dict[str, torch.Tensor]
    cond: dict[str, torch.Tensor]
    views: MultiViewFeatures
    query_extra: dict[str, torch.Tensor] = field(default_factory=dict)
    memory: Tokens | None = None
    context: Tokens | None = None
    references: dict[str, torch.Tensor] | None = None


class KeypointAttention(nn.Module):
    """The spatial sublayer of a block: each task's keypoints from its anchors and modulated queries, all tasks
    sampled by one Spatial Deformable Attention call."""

    def __init__(self, keypoints: dict[str, nn.Module], deform: SpatialDeformableAttention):
        super().__init__()
        self.keypoints = nn.ModuleDict(keypoints)
        self.deform = deform
        self.box_tasks = frozenset(t for t in keypoints if TASKS[t].box)  # their keypoints read the decoded box

    def forward(self, h: torch.Tensor, anchors: dict[str, torch.Tensor], views: MultiViewFeatures) -> torch.Tensor:
        """h (B, N, C) with the tasks' queries in the order of `anchors` (task -> metric anchors) -> (B, N, C)."""
        hs = h.split([a.shape[1] for a in anchors.values()], dim=1)
        points = [
            self.keypoints[t](decode_box(a)[0] if t in self.box_tasks else a, h_t)
            for (t, a), h_t in zip(anchors.items(), hs)
        ]
        return self.deform(h, points, views)


class UnifiedDiffusionDecoder(nn.Module):
    """Decoder over a subset of tasks (all of them in the unified layout; perception or planning when separate).

    tasks: task -> points per anchor (a box task: its anchor dimension); every task's embedding, keypoints and
    heads come from its `TaskSpec`. Keypoint options: `num_learnable_pts` learnable box points beside the 7 fixed
    ones, map points lifted to `map_heights` with `map_offsets` learned offsets each, waypoints at `plan_heights`.
    The motion head (`motion_modes` x `motion_horizon` waypoints) serves the task whose spec asks for it.
    """

    def __init__(
        self,
        tasks: dict[str, int],
        normalizer: AnchorNormalizer,
        *,
        dim: int,
        num_blocks: int,
        num_heads: int,
        num_views: int,
        num_levels: int,
        temporal: bool,
        ffn_ratio: float,
        num_freqs: int,
        motion_modes: int,
        motion_horizon: int,
        num_learnable_pts: int,
        map_offsets: int,
        map_heights,
        plan_heights,
        attn_dropout: float,
    ):
        super().__init__()
        unknown = set(tasks) - set(TASKS)
        if unknown:
            raise ValueError(f"UnifiedDiffusionDecoder: unknown tasks {sorted(unknown)}; the tasks are {sorted(TASKS)}")
        self.tasks = dict(tasks)
        self.specs = {t: TASKS[t] for t in self.tasks}
        self.normalizer = normalizer
        self.embed = nn.ModuleDict(
            {t: AnchorEmbedding(spec.flat_dim(self.tasks[t]), dim, num_freqs) for t, spec in self.specs.items()}
        )
        self.task_embed = nn.Embedding(len(self.tasks), dim)
        options = dict(
            num_learnable_pts=num_learnable_pts,
            map_offsets=map_offsets,
            map_heights=map_heights,
            plan_heights=plan_heights,
        )

        def spatial():
            deform = SpatialDeformableAttention(dim, num_heads, num_levels, num_views, dropout=attn_dropout)
            return KeypointAttention(
                {t: s.keypoints(dim, self.tasks[t], **options) for t, s in self.specs.items()}, deform
            )

        self.blocks = nn.ModuleList(
            DecoderBlock(dim, num_heads, spatial(), temporal, ffn_ratio) for _ in range(num_blocks)
        )
        self.heads = nn.ModuleList(
            nn.ModuleDict({t: s.head(dim, self.tasks[t]) for t, s in self.specs.items()}) for _ in self.blocks
        )
        self.motion_task = next((t for t, s in self.specs.items() if s.motion), None)
        self.motion = (
            nn.ModuleList(MotionHead(dim, motion_modes, motion_horizon) for _ in self.blocks)
            if self.motion_task is not None
            else None
        )
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """adaLN-Zero (DiT's initialize_weights): every block's modulation starts at 0, so the gates do and each
        block is the identity; regression branches start at zero too, so that every head's first prediction is its
        (noisy) anchor itself: smooth k-means trajectories instead of random per-waypoint offsets."""
        zeroed = [block.adaLN_modulation[-1] for block in self.blocks]
        zeroed += [h.reg[-1] for heads in self.heads for h in heads.values()]
        zeroed += [m.reg[-1] for m in self.motion or []]
        for layer in zeroed:
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def embed_anchor(self, task: str, anchor: torch.Tensor) -> torch.Tensor:
        """Metric anchors (B, N, 11) or (B, N, P, 2) -> positional embedding (B, N, C)."""
        u = self.normalizer.encode(anchor, self.specs[task].space)
        return self.embed[task](u.flatten(2))

    def embed_anchors(self, anchors: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([self.embed_anchor(t, a) for t, a in anchors.items()], dim=1)  # (B, N, C)

    def forward(self, inputs: DecoderInputs) -> tuple[list[dict], Tokens]:
        """Returns one dict of head outputs per block and the final query tokens (feat, pos, valid) (B, N, C)."""
        anchors = inputs.anchors
        references = {t: (inputs.references or {}).get(t, a) for t, a in anchors.items()}
        sizes = [a.shape[1] for a in anchors.values()]
        device = self.task_embed.weight.device
        task_index = torch.arange(len(sizes), device=device).repeat_interleave(torch.tensor(sizes, device=device))
        cond = torch.stack([inputs.cond[t] for t in anchors], dim=1)  # (B, T, C)
        pos = self.embed_anchors(anchors)
        extra = [self.task_embed.weight[list(self.tasks).index(t)] + inputs.query_extra.get(t, 0.0) for t in anchors]
        q = pos + torch.cat([e.expand(pos.shape[0], n, -1) for e, n in zip(extra, sizes)], dim=1)  # (B, N, C)
        outputs = []
        for i, block in enumerate(self.blocks):
            q = block(q, cond, task_index, pos, (anchors, inputs.views), inputs.memory, inputs.context)
            out = self._heads(i, references, q.split(sizes, dim=1), pos.split(sizes, dim=1))
            outputs.append(out)
            anchors = references = {t: out[t]["anchor"].detach() for t in anchors}  # next block's anchors
            pos = self.embed_anchors(anchors)
        return outputs, Tokens(q, pos, torch.ones_like(q[..., 0], dtype=torch.bool))

    def _heads(self, i, anchors, qs, poss) -> dict:
        """Every head refines its reference anchor in the diffusion space ([-1, 1] per coordinate), where a unit of
        network output is a comparable step for every task; the refined anchor is returned in metres."""
        out = {}
        for (t, a), q_t, pos_t in zip(anchors.items(), qs, poss):
            space = self.specs[t].space
            out[t] = self.heads[i][t](q_t, pos_t, self.normalizer.encode(a, space))
            out[t]["anchor"] = self.normalizer.decode(out[t]["anchor"], space)
            if t == self.motion_task:
                out["motion"] = self.motion[i](q_t, out[t]["anchor"])
        return out
