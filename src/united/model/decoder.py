"""Unified Diffusion Decoder: L adaLN-Zero blocks over the joint agent + map + planning query set, with task
heads after every block that refine the anchors (iterative refinement, detached between blocks)."""

from __future__ import annotations

import torch
from torch import nn

from united.data.schema import AGENT_CLASSES, MAP_CLASSES
from united.model.blocks import DecoderBlock, Tokens, mlp
from united.model.deform_attn import SpatialDeformableAttention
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


class UnifiedDiffusionDecoder(nn.Module):
    """Decoder over a subset of tasks (all of them in the unified layout; perception or planning when separate).

    tasks: task -> points per anchor ("agent" -> 11-d box, "map" -> polyline points, plan groups -> waypoints).
    Keypoints (engineer B's modules): 7 fixed + learnable box points, map points lifted to `map_heights` with
    learned offsets, waypoints at 0 / 0.5 m (B's KeypointGenerator holds a single plan group, so the decoder
    composes the per-kind modules to support the two Bench2Drive groups).
    """

    def __init__(self, tasks: dict[str, int], normalizer: AnchorNormalizer, dim: int = 256, num_blocks: int = 6,
                 num_heads: int = 8, num_views: int = 6, num_levels: int = 4, temporal: bool = True,
                 ffn_ratio: float = 4.0, num_freqs: int = 8, motion_modes: int = 6, motion_horizon: int = 12,
                 num_learnable_pts: int = 6, map_offsets: int = 1, map_heights=(-0.5, 0.0, 0.5),
                 plan_heights=(0.0, 0.5), attn_dropout: float = 0.1):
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

        self.blocks = nn.ModuleList(
            DecoderBlock(dim, num_heads, SpatialDeformableAttention(dim, num_heads, num_levels, num_views,
                                                                    dropout=attn_dropout), temporal, ffn_ratio)
            for _ in range(num_blocks))
        self.keypoints = nn.ModuleList(nn.ModuleDict({t: keypoints(t) for t in self.tasks}) for _ in self.blocks)
        self.heads = nn.ModuleList(nn.ModuleDict({t: heads(t) for t in self.tasks}) for _ in self.blocks)
        self.motion = (nn.ModuleList(MotionHead(dim, motion_modes, motion_horizon) for _ in self.blocks)
                       if "agent" in self.tasks else None)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """adaLN-Zero blocks, and regression branches that start at zero, so that every head's first prediction
        is its (noisy) anchor itself: smooth k-means trajectories instead of random per-waypoint offsets."""
        for block in self.blocks:
            block.initialize_weights()
        regressors = [h.reg for heads in self.heads for h in heads.values()]
        regressors += [m.reg for m in self.motion or []]
        for reg in regressors:
            nn.init.zeros_(reg[-1].weight)
            nn.init.zeros_(reg[-1].bias)

    def embed_anchor(self, task: str, anchor: torch.Tensor) -> torch.Tensor:
        """Metric anchors (B, N, 11) or (B, N, P, 2) -> positional embedding (B, N, C)."""
        u = self.normalizer.encode(anchor, NORMALIZER_TASK[task])
        return self.embed[task](u.flatten(2))

    def forward(self, anchors: dict[str, torch.Tensor], cond: dict[str, torch.Tensor],
                features: list[torch.Tensor], ego2img: torch.Tensor, image_hw: tuple[int, int],
                query_extra: dict[str, torch.Tensor] | None = None, memory: Tokens | None = None,
                context: Tokens | None = None, references: dict[str, torch.Tensor] | None = None
                ) -> tuple[list[dict], Tokens]:
        """anchors: task -> metric (B, N_t, ...) noisy (or clean) anchors; cond: task -> C_k (B, C);
        query_extra: task -> (B, N_t or 1, C) added to the initial queries (command / ego status for planning);
        references: task -> metric anchors the first block's heads refine (default: `anchors`; later blocks refine
        the previous block's output). Returns one dict of head outputs per block and the final query tokens
        (feat, pos, valid) (B, N, C)."""
        query_extra = query_extra or {}
        references = {t: (references or {}).get(t, a) for t, a in anchors.items()}
        sizes = [a.shape[1] for a in anchors.values()]
        q = torch.cat([self.embed_anchor(t, a) + self.task_embed.weight[i] + query_extra.get(t, 0.0)
                       for i, (t, a) in enumerate(anchors.items())], dim=1)                      # (B, N, C)
        c = torch.cat([cond[t][:, None].expand(-1, n, -1) for t, n in zip(anchors, sizes)], dim=1)  # (B, N, C)
        outputs = []
        for block, kp_gen, heads, i in zip(self.blocks, self.keypoints, self.heads, range(len(self.blocks))):
            pos = torch.cat([self.embed_anchor(t, a) for t, a in anchors.items()], dim=1)        # (B, N, C)

            def sample(h, anchors=anchors, kp_gen=kp_gen, block=block):
                kps = [kp_gen[t](decode_box(a)[0] if t == "agent" else a, h_t)
                       for (t, a), h_t in zip(anchors.items(), h.split(sizes, dim=1))]
                return torch.cat([block.spatial_attn(h_t, k, features, ego2img, image_hw)
                                  for h_t, k in zip(h.split(sizes, dim=1), kps)], dim=1)

            q = block(q, c, pos, sample, memory, context)                                       # (B, N, C)
            out = self._heads(heads, i, references, q.split(sizes, dim=1), pos.split(sizes, dim=1))
            outputs.append(out)
            anchors = references = {t: out[t]["anchor"].detach() for t in anchors}  # next block's anchors
        pos = torch.cat([self.embed_anchor(t, a) for t, a in anchors.items()], dim=1)
        return outputs, Tokens(q, pos, torch.ones_like(q[..., 0], dtype=torch.bool))

    def _heads(self, heads, i, anchors, qs, poss) -> dict:
        """Every head refines its reference anchor in the diffusion space ([-1, 1] per coordinate), where a unit of
        network output is a comparable step for every task; the refined anchor is returned in metres."""
        out = {}
        for (t, a), q_t, pos_t in zip(anchors.items(), qs, poss):
            space = NORMALIZER_TASK[t]
            out[t] = heads[t](q_t, pos_t, self.normalizer.encode(a, space))
            out[t]["anchor"] = self.normalizer.decode(out[t]["anchor"], space)
            if t == "agent":
                out["motion"] = self.motion[i](q_t, out[t]["anchor"])
        return out
