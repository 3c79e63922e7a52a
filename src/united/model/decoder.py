"""Unified Diffusion Decoder: L adaLN-Zero blocks over the joint agent + map + planning query set, with task
heads after every block that refine the anchors (iterative refinement, detached between blocks)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from united.data.schema import AGENT_CLASSES, MAP_CLASSES
from united.model.blocks import DecoderBlock, Tokens, mlp
from united.model.deform_attn import MultiViewFeatures, SpatialDeformableAttention
from united.model.embedding import sinusoidal_encode
from united.model.heads import DetectionHead, MotionHead, PointSetHead
from united.model.keypoints import BoxKeypoints, PolylineKeypoints
from united.model.normalize import AGENT_DIM, AnchorNormalizer, decode_box

# planning groups: "plan" (NAVSIM trajectory), "path" and "traj" (Bench2Drive path + time-sampled trajectory)
PLAN_TASKS = ("plan", "path", "traj")
PERCEPTION_TASKS = ("agent", "map")
NORMALIZER_TASK = {"agent": "agent", "map": "map", "plan": "plan", "path": "path", "traj": "plan"}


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

    def forward(self, h: torch.Tensor, anchors: dict[str, torch.Tensor], views: MultiViewFeatures) -> torch.Tensor:
        """h (B, N, C) with the tasks' queries in the order of `anchors` (task -> metric anchors) -> (B, N, C)."""
        hs = h.split([a.shape[1] for a in anchors.values()], dim=1)
        points = [
            self.keypoints[t](decode_box(a)[0] if t == "agent" else a, h_t) for (t, a), h_t in zip(anchors.items(), hs)
        ]
        return self.deform(h, points, views)


class UnifiedDiffusionDecoder(nn.Module):
    """Decoder over a subset of tasks (all of them in the unified layout; perception or planning when separate).

    tasks: task -> points per anchor ("agent" -> 11-d box, "map" -> polyline points, plan groups -> waypoints).
    Keypoints: 7 fixed + learnable box points, map points lifted to `map_heights` with learned offsets, waypoints
    at `plan_heights` (one PolylineKeypoints per planning group, so both Bench2Drive groups are served).
    """

    def __init__(
        self,
        tasks: dict[str, int],
        normalizer: AnchorNormalizer,
        dim: int = 256,
        num_blocks: int = 6,
        num_heads: int = 8,
        num_views: int = 6,
        num_levels: int = 4,
        temporal: bool = True,
        ffn_ratio: float = 4.0,
        num_freqs: int = 8,
        motion_modes: int = 6,
        motion_horizon: int = 12,
        num_learnable_pts: int = 6,
        map_offsets: int = 1,
        map_heights=(-0.5, 0.0, 0.5),
        plan_heights=(0.0, 0.5),
        attn_dropout: float = 0.1,
    ):
        super().__init__()
        unknown = set(tasks) - set(PERCEPTION_TASKS + PLAN_TASKS)
        if unknown:
            raise ValueError(f"UnifiedDiffusionDecoder: unknown tasks {sorted(unknown)}")
        self.tasks = dict(tasks)
        self.normalizer = normalizer
        flat = {t: AGENT_DIM if t == "agent" else 2 * p for t, p in self.tasks.items()}
        self.embed = nn.ModuleDict({t: AnchorEmbedding(d, dim, num_freqs) for t, d in flat.items()})
        self.task_embed = nn.Embedding(len(self.tasks), dim)

        def keypoints(task):
            if task == "agent":
                return BoxKeypoints(dim, num_learnable_pts)
            if task == "map":
                return PolylineKeypoints(dim, self.tasks[task], map_offsets, map_heights, 2.0)
            return PolylineKeypoints(dim, self.tasks[task], 0, plan_heights, 2.0)

        def heads(task):
            if task == "agent":
                return DetectionHead(dim, len(AGENT_CLASSES))
            return PointSetHead(dim, len(MAP_CLASSES) if task == "map" else 1, self.tasks[task])

        def spatial():
            deform = SpatialDeformableAttention(dim, num_heads, num_levels, num_views, dropout=attn_dropout)
            return KeypointAttention({t: keypoints(t) for t in self.tasks}, deform)

        self.blocks = nn.ModuleList(
            DecoderBlock(dim, num_heads, spatial(), temporal, ffn_ratio) for _ in range(num_blocks)
        )
        self.heads = nn.ModuleList(nn.ModuleDict({t: heads(t) for t in self.tasks}) for _ in self.blocks)
        self.motion = (
            nn.ModuleList(MotionHead(dim, motion_modes, motion_horizon) for _ in self.blocks)
            if "agent" in self.tasks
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
        u = self.normalizer.encode(anchor, NORMALIZER_TASK[task])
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
            space = NORMALIZER_TASK[t]
            out[t] = self.heads[i][t](q_t, pos_t, self.normalizer.encode(a, space))
            out[t]["anchor"] = self.normalizer.decode(out[t]["anchor"], space)
            if t == "agent":
                out["motion"] = self.motion[i](q_t, out[t]["anchor"])
        return out
