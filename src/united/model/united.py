"""UniTeD: backbone + unified truncated diffusion over agent, map and planning anchors, the Unified Diffusion
Decoder, streaming memory with TTM, and the Anchor Refresh inference loop.

Choices where the paper is silent (one line each):
- tau_motion: motion modes are re-predicted from the agent query at every step and never fed back, so only the
  agent anchor is refreshed (with tau_detection); tau_motion has no anchor to act on and is not used.
- History frames in training reuse the current frame's command and ego status (the batch carries only those).
- predict() is streaming-only: it processes the current frame; history comes from the carried MemoryBank.
- Separate layout (Table 4 IDs 0-1), SparseDrive-style: a perception decoder (agent + map), then a planning
  decoder whose self-attention also reads the perception decoder's final tokens without a detach, as
  SparseDrive's motion planning head reads the detection / map instance features (motion_planning_head.py),
  so the planning loss trains perception too; perception reads no planning history. Each decoder has the
  unified decoder's depth L, so every query passes L blocks in either layout; both run at every denoising step.
- Memory t of a predicted frame is the last denoising level; TTM's t_cur is the sample's diffusion level.
- refine_from="anchor" (default): the first block's heads add their offsets to each query's clean anchor, and the
  noisy sample x_t enters through the query embedding and the keypoints. DiffusionDrive adds them to x_t itself
  ("sample"); then the heads must learn to cancel the noise waypoint by waypoint, and within the CPU budget the
  trajectories stayed jagged (benchmarks/README.md, "Planner diagnosis").
- unroll_prob: the paper trains every sample from noisy anchors (Eq. (1)), so its t = 0 pass never sees the first
  pass's prediction it gets at inference; the paper preset keeps that (0), the CPU default trains half the samples on
  the unrolled input (0.5, measured in docs/experiments.md).
"""

from __future__ import annotations

import torch
from torch import nn

from united.data.schema import FRAME_DT
from united.model.ars import AnchorRefresh
from united.model.backbone import ImageBackbone
from united.model.blocks import Tokens, mlp
from united.model.decoder import DecoderInputs, UnifiedDiffusionDecoder
from united.model.deform_attn import MultiViewFeatures
from united.model.diffusion import TruncatedDiffusion
from united.model.embedding import TimestepEmbedder
from united.model.losses import UniTeDCriterion
from united.model.normalize import AnchorNormalizer
from united.model.priors import load_anchor
from united.model.tasks import flavour_tasks
from united.model.temporal import MemoryBank, TemporalTransition

PARADIGM_CHOICES = {
    "layout": ("unified", "separate"),
    "perception": ("diffusion", "regression"),
    "planning": ("diffusion", "regression"),
}
REFINE_CHOICES = ("anchor", "sample")  # what the first decoder block's heads refine (module docstring)
EGO_STATUS_SCALE = (10.0, 10.0, 2.0, 2.0)  # vx, vy [m/s], ax, ay [m/s^2]: O(1) inputs for the ego-status MLP
# what of the ego status the planning queries read: all of it (NAVSIM's agents), the velocity, or nothing, so that
# the cameras must carry the stop / go decision (the ego-status shortcut: Li et al., CVPR 2024; benchmarks/README.md
# "Why the checkpoint stops")
EGO_STATUS_INPUTS = {"full": (1.0, 1.0, 1.0, 1.0), "velocity": (1.0, 1.0, 0.0, 0.0), "none": None}


class UniTeD(nn.Module):
    """The full model; ``loss_dict = model(batch)`` trains, ``model.predict(batch, memory)`` streams inference.

    Every argument is required: the values live in conf/ (the sizes, ranges and loss weights in
    conf/model/net/*.yaml, the rest in the domain groups), nested modules may be given built.

    Args:
        anchors: task -> `.npy` path or array, for every task of the flavour (`united.model.tasks`): "agent"
            (Na, 11), "map" (Nm, 20, 2), and "plan" (Np, 8, 2) for planning_flavour="trajectory" or "path"
            (Npath, 20, 2) + "traj" (Ntraj, 6, 2) for "path_speed".
        backbone / diffusion: built modules or kwargs dicts (ImageBackbone, TruncatedDiffusion).
        dim, num_blocks, num_heads, num_views, num_levels, image_hw: sizes (C, L, heads, V, FPN levels, (H, W)).
        paradigm: {"layout": unified|separate, "perception": diffusion|regression, "planning": diffusion|regression}.
        memory: {"mode": off|raw|ttm, "queue_len": n}; memory_topk: task -> queries kept per frame (at most the
            task's anchors). ars: {"enabled", and tau per `TaskSpec.ars_key`}. decoder: the remaining
            UnifiedDiffusionDecoder options.
        refine_from: "anchor" | "sample": the first block refines each query's clean anchor or the noisy x_t.
        ego_status: "full" | "velocity" | "none": the ego status the planning queries read (EGO_STATUS_INPUTS).
        ego_dropout: the probability that a training sample's planning queries do not read the ego status (its
            embedding is dropped, not zeroed: zero is a real speed), so the cameras must carry the decision too.
        unroll_prob: the fraction of training samples that train a later pass of the inference schedule on the
            input inference gives it (`unrolled`); 0 trains every sample at a random level from the noisy anchors.
        normalizer: AnchorNormalizer or its kwargs (its ranges); loss_weights: loss term -> weight.
    """

    def __init__(
        self,
        anchors: dict,
        planning_flavour: str,
        backbone,
        diffusion,
        dim: int,
        num_blocks: int,
        num_heads: int,
        num_views: int,
        num_levels: int,
        image_hw,
        paradigm: dict,
        memory: dict,
        memory_topk: dict,
        ars: dict,
        decoder: dict,
        refine_from: str,
        ego_status: str,
        ego_dropout: float,
        unroll_prob: float,
        normalizer,
        loss_weights: dict,
    ):
        super().__init__()
        if refine_from not in REFINE_CHOICES:
            raise ValueError(f"refine_from={refine_from!r}; choose one of {REFINE_CHOICES}")
        self.refine_from = refine_from
        if not 0.0 <= unroll_prob <= 1.0:
            raise ValueError(f"unroll_prob={unroll_prob} must lie in [0, 1]")
        self.unroll_prob = float(unroll_prob)
        self.specs = {spec.name: spec for spec in flavour_tasks(planning_flavour)}
        self.tasks = tuple(self.specs)
        self.plan_tasks = tuple(t for t, spec in self.specs.items() if not spec.perception)
        self.paradigm = self._check_paradigm(paradigm)
        self.image_hw, self.num_views, self.dim = tuple(image_hw), num_views, dim
        self._register_anchors(anchors)
        self.backbone = self._build(backbone, ImageBackbone, out_dim=dim, num_levels=num_levels)
        self.diffusion = self._build(diffusion, TruncatedDiffusion)
        self.normalizer = self._build(normalizer, AnchorNormalizer)
        self.t_embedder = TimestepEmbedder(dim)
        self.command_embed = nn.Embedding(4, dim)  # Command: left, straight, right, unknown
        # LayerNorm inside (SparseDrive's linear_relu_ln): without it a speed change moved the planning queries far
        # less than a command change, and under the regression loss that shares them the score head kept the class
        # prior (the stationary anchor at every speed; README "Results on the synthetic world")
        if ego_status not in EGO_STATUS_INPUTS:
            raise ValueError(f"ego_status={ego_status!r}; choose one of {tuple(EGO_STATUS_INPUTS)}")
        self.ego_status = ego_status
        if not 0.0 <= ego_dropout <= 1.0:
            raise ValueError(f"ego_dropout={ego_dropout} must lie in [0, 1]")
        self.ego_dropout = float(ego_dropout)
        self.ego_embed = mlp(4, dim, dim) if EGO_STATUS_INPUTS[ego_status] else None
        if self.ego_embed is not None:  # the read components, each scaled to O(1); a constant of the model
            read = torch.tensor(EGO_STATUS_INPUTS[ego_status]) / torch.tensor(EGO_STATUS_SCALE)
            self.register_buffer("ego_read", read, persistent=False)

        self.memory_mode, self.queue_len = (self._option(memory, "memory", k) for k in ("mode", "queue_len"))
        self.memory_topk = {
            t: min(int(self._option(memory_topk, "memory_topk", t)), self.num_anchors(t)) for t in self.tasks
        }
        self.ttm = TemporalTransition(dim) if self.memory_mode == "ttm" else None
        self.new_memory()  # validates the memory options early

        points = {t: self.anchor(t).shape[1] for t in self.tasks}  # waypoints, polyline points, or box dimensions
        kw = dict(
            normalizer=self.normalizer,
            dim=dim,
            num_blocks=num_blocks,
            num_heads=num_heads,
            num_views=num_views,
            num_levels=num_levels,
            temporal=self.memory_mode != "off",
            **decoder,
        )
        perception = tuple(t for t in self.tasks if self.specs[t].perception)
        groups = [self.tasks] if self.paradigm["layout"] == "unified" else [perception, self.plan_tasks]
        self.decoders = nn.ModuleList(UnifiedDiffusionDecoder({t: points[t] for t in g}, **kw) for g in groups)

        enabled = bool(self._option(ars, "ars", "enabled"))
        self.ars = AnchorRefresh(
            {t: float(self._option(ars, "ars", spec.ars_key)) if enabled else 0.0 for t, spec in self.specs.items()}
        )
        self.criterion = UniTeDCriterion(self.normalizer, self.specs.values(), loss_weights)

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _option(options: dict, group: str, key: str):
        if key not in options:
            raise ValueError(f"UniTeD: {group}.{key} is missing (given: {sorted(options)})")
        return options[key]

    @staticmethod
    def _build(spec, factory, **defaults):
        if spec is None or isinstance(spec, dict):
            return factory(**{**defaults, **(spec or {})})
        return spec

    @classmethod
    def _check_paradigm(cls, paradigm: dict) -> dict:
        out = {key: cls._option(paradigm, "paradigm", key) for key in PARADIGM_CHOICES}
        for key, choices in PARADIGM_CHOICES.items():
            if out[key] not in choices:
                raise ValueError(f"paradigm.{key}={out[key]!r}; choose one of {choices}")
        return out

    def _register_anchors(self, anchors: dict) -> None:
        for task, spec in self.specs.items():
            if task not in anchors:
                raise ValueError(f"UniTeD: anchors[{task!r}] is missing (tasks: {self.tasks})")
            a = load_anchor(task, anchors[task])
            want = spec.anchor_shape
            if a.dim() != 1 + len(want) or any(w is not None and w != s for w, s in zip(want, a.shape[1:])):
                raise ValueError(
                    f"UniTeD: anchors[{task!r}] has shape {tuple(a.shape)}, expected (N, "
                    f"{', '.join('P' if w is None else str(w) for w in want)})"
                )
            self.register_buffer(f"anchor_{task}", a)  # frozen prior, as DiffusionDrive

    def anchor(self, task: str) -> torch.Tensor:
        return getattr(self, f"anchor_{task}")

    def num_anchors(self, task: str) -> int:
        return self.anchor(task).shape[0]

    def diffused(self, task: str) -> bool:
        return self.paradigm[self.specs[task].role] == "diffusion"

    def new_memory(self) -> MemoryBank:
        shapes = {t: tuple(self.anchor(t).shape[1:]) for t in self.tasks}
        return MemoryBank(
            self.dim,
            self.memory_topk,
            shapes,
            self.queue_len,
            self.memory_mode,
            box_tasks=tuple(t for t, spec in self.specs.items() if spec.box),
            frame_interval=FRAME_DT,
        )

    # ------------------------------------------------------------------ shared pieces
    def extract(self, img: torch.Tensor) -> list[list[torch.Tensor]]:
        """img (B, T', V, 3, H, W) -> per frame a list of FPN levels (B*V, C, H_l, W_l); one backbone call."""
        B, T, V = img.shape[:3]
        levels = self.backbone(img.flatten(0, 2))  # [(B*T'*V, C, H_l, W_l)]
        return [[f.unflatten(0, (B, T, V))[:, k].flatten(0, 1) for f in levels] for k in range(T)]

    def encode(self, task: str, anchor: torch.Tensor) -> torch.Tensor:
        return self.normalizer.encode(anchor, self.specs[task].space)

    def prior(self, task: str) -> torch.Tensor:
        """The task's anchor prior in the diffusion space (N, ...)."""
        return self.encode(task, self.anchor(task))

    def decode(self, task: str, u: torch.Tensor) -> torch.Tensor:
        return self.normalizer.decode(u.clamp(-1.0, 1.0), self.specs[task].space)  # clamp as DiffusionDrive

    @staticmethod
    def scores(task: str, out: dict) -> torch.Tensor:
        """ARS / memory confidence (B, N): max class sigmoid (agent, map) or sigmoid of the plan score."""
        return out[task]["logits"].sigmoid().amax(dim=-1)

    def memory_tokens(self, readout, t_cur: torch.Tensor) -> Tokens | None:
        """TTM-aligned (or raw) history tokens with positional embeddings of their moved anchors."""
        if readout is None or not bool(readout.valid.any()):
            return None
        feat = readout.queries
        if self.ttm is not None:
            feat = self.ttm(readout.slot_queries(), readout.t_hist, t_cur, readout.dk).flatten(1, 2)
        owner = {t: dec for dec in self.decoders for t in dec.tasks}
        B, n = readout.t_hist.shape
        pos = torch.cat(
            [owner[t].embed_anchor(t, a.flatten(1, 2)).view(B, n, a.shape[2], -1) for t, a in readout.anchors.items()],
            dim=2,
        )  # (B, n, K_total, C)
        return Tokens(feat, pos.flatten(1, 2), readout.valid)

    @staticmethod
    def history_of(memory: Tokens | None, readout, tasks) -> Tokens | None:
        """The history tokens of `tasks` only, the others masked out: in the separate layout perception reads no
        planning history (SparseDrive's detection and map heads keep instance banks of their own)."""
        if memory is None:
            return None
        device = memory.valid.device
        own = torch.cat(
            [torch.full((a.shape[2],), t in tasks, dtype=torch.bool, device=device) for t, a in readout.anchors.items()]
        )  # one slot's tokens, the tasks in the order of readout.anchors
        return memory._replace(valid=memory.valid & own.repeat(readout.num_slots))

    def decode_pass(self, x: dict[str, torch.Tensor], t: torch.Tensor, frame: dict, readout):
        """One denoising pass of every decoder. x: task -> normalised anchors (B, N, ...); t (B,) diffusion level of
        the diffused tasks (regression tasks use t = 0). Returns the per-block outputs and final tokens per task."""
        zero = torch.zeros_like(t)
        cond = {k: self.t_embedder(t if self.diffused(k) else zero) for k in self.tasks}  # task -> (B, C)
        plan_extra = self.command_embed(frame["command"])  # (B, C)
        if self.ego_embed is not None:
            ego = self.ego_embed(frame["ego_status"] * self.ego_read)  # (B, C)
            plan_extra = plan_extra + (ego if frame["ego_keep"] is None else ego * frame["ego_keep"])
        plan_extra = plan_extra[:, None]  # (B, 1, C)
        extra = {k: plan_extra for k in self.plan_tasks}
        memory = self.memory_tokens(readout, t)
        blocks, tokens, context, seen = None, {}, None, []
        for dec in self.decoders:
            seen += dec.tasks  # a decoder reads the history of its own tasks and of the decoders before it
            anchors = {k: self.decode(k, x[k]) for k in dec.tasks}
            refs = (
                {k: self.decode(k, self.prior(k)).expand_as(anchors[k]) for k in dec.tasks}
                if self.refine_from == "anchor"
                else None
            )
            history = self.history_of(memory, readout, seen)
            outs, final = dec(DecoderInputs(anchors, cond, frame["views"], extra, history, context, refs))
            blocks = outs if blocks is None else [{**a, **b} for a, b in zip(blocks, outs)]
            sizes = [x[k].shape[1] for k in dec.tasks]
            tokens.update(zip(dec.tasks, final.feat.split(sizes, dim=1)))
            context = final  # perception tokens for the planning decoder (separate layout), not detached
        return blocks, tokens

    def clean_or_noisy(self, B: int, t: torch.Tensor | int, generator=None) -> dict[str, torch.Tensor]:
        """Normalised anchors per task: noised to t (clamped) for diffused tasks, the clean prior otherwise."""
        x = {}
        for k in self.tasks:
            u0 = self.prior(k).expand(B, *self.anchor(k).shape)
            if self.diffused(k):
                noise = torch.randn(u0.shape, generator=generator, device=u0.device)
                u0 = self.diffusion.add_noise(u0, noise, t).clamp(-1.0, 1.0)
            x[k] = u0
        return x

    def push_memory(self, bank: MemoryBank, last: dict, tokens: dict, t, timestamp, ego2global) -> None:
        bank.push(
            {k: tokens[k] for k in self.tasks},
            {k: last[k]["anchor"] for k in self.tasks},
            {k: self.scores(k, last) for k in self.tasks},
            t,
            timestamp,
            ego2global,
        )

    def frame_inputs(self, batch: dict, features, k: int) -> dict:
        """Frame k's decoder inputs; its MultiViewFeatures are built here once and serve every denoising step."""
        return {
            "views": MultiViewFeatures.build(features, batch["ego2img"][:, k], self.image_hw),
            "command": batch["command"],
            "ego_status": batch["ego_status"],
            "ego_keep": batch.get("ego_keep"),  # (B, 1) 0 / 1 in training with ego_dropout, else None
        }

    def sample_t(self, B: int, device) -> torch.Tensor:
        if not any(self.diffused(k) for k in self.tasks):
            return torch.zeros(B, dtype=torch.long, device=device)  # regression: a fixed t = 0
        return self.diffusion.sample_train_timesteps(B, device)

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        """Training step: history frames (no grad, independent t) fill the memory, then the current frame."""
        img = batch["img"]  # (B, T, V, 3, H, W)
        B, T = img.shape[:2]
        if self.ego_dropout > 0 and self.ego_embed is not None:
            keep = torch.rand(B, 1, device=img.device) >= self.ego_dropout
            batch = {**batch, "ego_keep": keep.to(batch["ego_status"].dtype)}  # one draw per clip, every frame
        bank = self.new_memory()
        if self.memory_mode != "off" and T > 1:
            with torch.no_grad():
                for k, feats in enumerate(self.extract(img[:, :-1])):
                    t_k = self.sample_t(B, img.device)
                    blocks, tokens = self.decode_pass(
                        self.clean_or_noisy(B, t_k),
                        t_k,
                        self.frame_inputs(batch, feats, k),
                        bank.read(batch["ego2global"][:, k], batch["timestamp"][:, k]),
                    )
                    self.push_memory(bank, blocks[-1], tokens, t_k, batch["timestamp"][:, k], batch["ego2global"][:, k])
                    bank.reset(~batch["frame_valid"][:, k])  # padded history before the scene start
        t = self.sample_t(B, img.device)
        frame = self.frame_inputs(batch, self.extract(img[:, -1:])[0], T - 1)
        readout = bank.read(batch["ego2global"][:, -1], batch["timestamp"][:, -1])
        x = self.clean_or_noisy(B, t)
        if self.unroll_prob > 0 and len(self.schedule()) > 1:
            x, t = self.unrolled(x, t, frame, readout)
        blocks, _ = self.decode_pass(x, t, frame, readout)
        return self.criterion(blocks, batch, {k: self.anchor(k) for k in self.tasks})

    def unrolled(self, x: dict, t: torch.Tensor, frame: dict, readout) -> tuple[dict, torch.Tensor]:
        """A fraction ``unroll_prob`` of the samples trains a later pass j >= 1 of the inference schedule on the
        input that inference gives it: passes 0..j-1 run without grad from the noisy start (DDIM + ARS), as in
        predict(). Without it the t = 0 pass only ever sees x_t near the anchors, while at inference it gets the
        first pass's prediction (docs/experiments.md, "unrolled training closes the inference gap")."""
        B, steps = t.shape[0], self.schedule()
        j = int(torch.randint(1, len(steps), ()))
        with torch.no_grad():
            x_j = self.start_sample(B, t.device)
            for t_i, t_prev in steps[:j]:
                _, _, x_j, _ = self.denoise_step(x_j, t_i, t_prev, frame, readout)
        pick = torch.rand(B, device=t.device) < self.unroll_prob
        x = {k: torch.where(pick.view(B, *(1,) * (v.dim() - 1)), x_j[k], v) for k, v in x.items()}
        return x, torch.where(pick, steps[j][0], t)

    # ------------------------------------------------------------------ inference
    def start_sample(self, B: int, device, generator=None, start: str = "noisy") -> dict[str, torch.Tensor]:
        """The first input of the inference schedule: diffused tasks' priors noised to the truncated start (or
        clean, ``start="clean"``), regression tasks' clean priors."""
        x = {}
        for k in self.tasks:
            p = self.prior(k).expand(B, *self.anchor(k).shape)
            x[k] = self.diffusion.init_sample(p, generator, start).clamp(-1, 1) if self.diffused(k) else p
        return x

    def denoise_step(self, x: dict, t: int, t_prev: int, frame: dict, readout, generator=None):
        """One iteration of Algorithm 1: decode x at level t, then DDIM to t_prev for the confident queries and an
        anchor refresh for the others. Returns the per-block outputs, final tokens, x_{t_prev} and the refresh mask."""
        B = next(iter(x.values())).shape[0]
        device = next(iter(x.values())).device
        blocks, tokens = self.decode_pass(x, torch.full((B,), t, device=device), frame, readout)
        last, x_next, refreshed = blocks[-1], dict(x), {}
        for k in self.tasks:
            if self.diffused(k):
                x0 = self.encode(k, last[k]["anchor"]).clamp(-1, 1)
                x_next[k], refreshed[k] = self.ars.step(
                    self.diffusion, x[k], x0, self.scores(k, last), self.prior(k), t, t_prev, k, generator
                )
        return blocks, tokens, x_next, refreshed

    def schedule(self) -> list[tuple[int, int]]:
        """(t, t_prev) pairs: the DDIM list when anything diffuses, else a single pass at t = 0."""
        if not any(self.diffused(k) for k in self.tasks):
            return [(0, -1)]
        return [(t, self.diffusion.prev_timestep(t)) for t in self.diffusion.timesteps]

    @torch.no_grad()
    def predict(
        self,
        batch: dict,
        memory: MemoryBank | None = None,
        generator: torch.Generator | None = None,
        start: str = "noisy",
    ) -> dict:
        """Streaming inference on the current frame with Anchor Refresh; memory is carried and reset at scene start.
        ``start``: "noisy" (anchors noised to the truncated start, the paper's inference) or "clean" (the anchors
        themselves)."""
        bank = memory if memory is not None else self.new_memory()
        bank.reset(batch["scene_start"])
        img = batch["img"]
        B, T = img.shape[:2]
        frame = self.frame_inputs(batch, self.extract(img[:, -1:])[0], T - 1)
        readout = bank.read(batch["ego2global"][:, -1], batch["timestamp"][:, -1])
        x = self.start_sample(B, img.device, generator, start)
        intermediates = []
        for t, t_prev in self.schedule():
            blocks, tokens, x, refreshed = self.denoise_step(x, t, t_prev, frame, readout, generator)
            last = blocks[-1]
            plan = self.plan_outputs(last)
            intermediates.append(
                {
                    "t": t,
                    "t_prev": t_prev,
                    "candidates": plan["candidates"],
                    "selected": plan["traj"],
                    "refreshed": refreshed,
                }
            )
        self.push_memory(
            bank,
            last,
            tokens,
            torch.full((B,), t, device=img.device),
            batch["timestamp"][:, -1],
            batch["ego2global"][:, -1],
        )
        return {
            **self.perception_outputs(last),
            "plan": self.plan_outputs(last),
            "memory": bank,
            "intermediates": intermediates,
        }

    def perception_outputs(self, last: dict) -> dict:
        """The prediction entries of every perception task (its ``TaskSpec.outputs``) from the last block."""
        return self.task_outputs(last, "perception")

    def plan_outputs(self, last: dict) -> dict:
        """The planning entries of the flavour's planning groups (their ``TaskSpec.outputs``): the selected
        trajectory, its candidates and scores, and what the flavour adds (path_speed: the path and the speed)."""
        return self.task_outputs(last, "planning")

    def task_outputs(self, last: dict, role: str) -> dict:
        out = {}
        for name, spec in self.specs.items():
            if spec.role == role:
                entries = spec.outputs(name, last)
                if clash := out.keys() & entries.keys():
                    raise ValueError(f"UniTeD: task {name!r} gives the {role} outputs {sorted(clash)} again")
                out.update(entries)
        return out
