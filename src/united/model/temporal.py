"""Streaming memory: the Temporal Transition Module (TTM, Eq. (2)-(3)) and the memory bank of past task queries."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from united.model.embedding import timestep_embedding
from united.model.normalize import COS_YAW, SIN_YAW, VX, VY, X, Z

MEMORY_MODES = ("off", "raw", "ttm")  # off: no memory; raw: history fed as is; ttm: history aligned by the TTM


class TemporalTransition(nn.Module):
    """TTM: re-projects historical queries to the current noise level (Eq. (2)-(3)).

    C_{k-i} = MLP([TE(t_{k-i}), TE(t_k - t_{k-i}), TE(dk_i)]);  gamma, beta = MLP(C_{k-i});
    Q~_{k-i} = (1 + gamma) * LN(Q_{k-i}) + beta.
    The last modulation layer is zero-initialised (DiT adaLN-Zero), so an untrained TTM is a plain LayerNorm.
    """

    def __init__(self, dim: int, freq_dim: int = 256):
        super().__init__()
        self.freq_dim = freq_dim
        self.cond_mlp = nn.Sequential(nn.Linear(3 * freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))  # Eq. (2)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))  # Eq. (3), gamma and beta
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        nn.init.zeros_(self.modulation[-1].weight)
        nn.init.zeros_(self.modulation[-1].bias)

    def condition(self, t_hist: Tensor, t_cur: Tensor, dk: Tensor) -> Tensor:
        """Eq. (2): t_hist (B, n), t_cur (B,), dk (B, n) -> C_{k-i} (B, n, C)."""
        delta_t = t_cur.unsqueeze(-1) - t_hist  # (B, n) relative noise-scale shift
        te = [timestep_embedding(v, self.freq_dim) for v in (t_hist, delta_t, dk)]  # 3 x (B, n, F)
        return self.cond_mlp(torch.cat(te, dim=-1))  # (B, n, C)

    def forward(self, q_hist: Tensor, t_hist: Tensor, t_cur: Tensor, dk: Tensor) -> Tensor:
        """q_hist (B, n, K, C) -> aligned history (B, n, K, C)."""
        gamma, beta = self.modulation(self.condition(t_hist, t_cur, dk)).chunk(2, dim=-1)  # 2 x (B, n, C)
        return (1 + gamma.unsqueeze(2)) * self.norm(q_hist) + beta.unsqueeze(2)  # Eq. (3)


def move_boxes(box11: Tensor, cur_from_hist: Tensor, dt: Tensor) -> Tensor:
    """(B, K, 11) metric agent anchors of a past frame -> the current ego frame.

    Constant velocity over dt (B,) seconds in the past frame, then the rigid transform (B, 4, 4): centre moved,
    heading (cos, sin) and velocity rotated, log sizes and vz kept (SparseDrive's ``anchor_projection``).
    """
    b = box11.double()
    rot, trans = cur_from_hist[:, None, :3, :3], cur_from_hist[:, None, :3, 3]  # (B, 1, 3, 3), (B, 1, 3)
    centre = b[..., X : Z + 1].clone()
    centre[..., :2] += b[..., VX : VY + 1] * dt[:, None, None]  # constant-velocity motion to the current time
    centre = (rot @ centre.unsqueeze(-1)).squeeze(-1) + trans  # (B, K, 3)
    cos_sin = (rot[..., :2, :2] @ b[..., [COS_YAW, SIN_YAW]].unsqueeze(-1)).squeeze(-1)  # (B, K, 2)
    vel = (rot[..., :2, :2] @ b[..., VX : VY + 1].unsqueeze(-1)).squeeze(-1)  # (B, K, 2)
    out = b.clone()
    out[..., X : Z + 1] = centre
    out[..., SIN_YAW], out[..., COS_YAW] = cos_sin[..., 1], cos_sin[..., 0]
    out[..., VX : VY + 1] = vel
    return out.to(box11.dtype)


def move_points(points: Tensor, cur_from_hist: Tensor) -> Tensor:
    """(B, K, P, 2) ground-plane points (z = 0) of a past ego frame -> the current ego frame."""
    rot, trans = cur_from_hist[:, None, None, :2, :2], cur_from_hist[:, None, None, :2, 3]  # (B,1,1,2,2), (B,1,1,2)
    moved = (rot @ points.double().unsqueeze(-1)).squeeze(-1) + trans
    return moved.to(points.dtype)


@dataclass
class MemoryReadout:
    """History for the temporal cross-attention; slot i holds frame k-1-i (most recent first).

    Tokens are slot-major: slot i occupies [i * K_total, (i + 1) * K_total), and within a slot the tasks follow
    the order of ``anchors`` (``MemoryBank.task_slices``). ``queries.view(B, n, K_total, C)`` gives the TTM layout.
    """

    queries: Tensor  # (B, n * K_total, C), zero where not valid
    t_hist: Tensor  # (B, n) noise level of each slot (0 for empty slots)
    dk: Tensor  # (B, n) frame interval (t_cur - t_slot) / frame_interval, fractional (0 for empty slots)
    valid: Tensor  # (B, n * K_total) bool, False for empty or reset slots
    anchors: dict[str, Tensor]  # task -> (B, n, K_task, *anchor_shape) metric anchors in the current ego frame

    @property
    def num_slots(self) -> int:
        return self.t_hist.shape[1]

    def slot_queries(self) -> Tensor:
        """(B, n, K_total, C) view for ``TemporalTransition``."""
        return self.queries.view(self.queries.shape[0], self.num_slots, -1, self.queries.shape[-1])


@dataclass
class _Frame:
    queries: dict[str, Tensor]  # task -> (B, K_task, C), detached
    anchors: dict[str, Tensor]  # task -> (B, K_task, *anchor_shape), detached, metric, that frame's ego frame
    t: Tensor  # (B,)
    timestamp: Tensor  # (B,) float64 seconds
    ego2global: Tensor  # (B, 4, 4) float64
    valid: Tensor  # (B,) bool

    def first_rows(self, n: int) -> _Frame:
        """The frame restricted to batch rows [:n]."""
        return _Frame(
            {k: q[:n] for k, q in self.queries.items()},
            {k: a[:n] for k, a in self.anchors.items()},
            self.t[:n],
            self.timestamp[:n],
            self.ego2global[:n],
            self.valid[:n],
        )


class MemoryBank:
    """Queue of the last ``queue_len`` frames of top-k task queries, per batch element (streaming batches).

    Not an nn.Module: it holds run-time state only, never saved in checkpoints. Row b is one stream (one slot of
    ``SceneStreamSampler``). When the batch shrinks from B to B' < B (the streams that ran out of scenes at the end
    of a split), the bank keeps rows [:B'] of every stored frame: the sampler orders its slots longest first, so
    the rows that remain are the first B' slots, continuing the same streams. A larger batch (a new stream
    layout) clears the bank. A caller with any other layout must start a new bank (or reset every row).
    """

    def __init__(
        self,
        dim: int,
        topk: dict[str, int],
        anchor_shapes: dict[str, tuple[int, ...]],
        queue_len: int,
        mode: str,
        box_tasks: tuple[str, ...],
        frame_interval: float,
    ):
        """topk: task -> queries kept per frame; anchor_shapes: task -> one anchor's shape; box_tasks: the tasks
        whose anchors are 11-d boxes (moved with their velocity); frame_interval: seconds per frame step."""
        self.topk = dict(topk)
        self.anchor_shapes = {k: tuple(v) for k, v in anchor_shapes.items()}
        if mode not in MEMORY_MODES:
            raise ValueError(f"MemoryBank: mode={mode!r}; choose one of {MEMORY_MODES}")
        if set(self.topk) != set(self.anchor_shapes):
            raise ValueError(
                f"MemoryBank: topk tasks {sorted(self.topk)} != anchor_shapes tasks {sorted(self.anchor_shapes)}"
            )
        if queue_len < 1 or frame_interval <= 0:
            raise ValueError(f"MemoryBank: queue_len={queue_len} must be >= 1, frame_interval={frame_interval} > 0")
        self.dim, self.queue_len, self.mode, self.frame_interval = dim, queue_len, mode, frame_interval
        self.box_tasks = tuple(box_tasks)
        self.tokens_per_slot = sum(self.topk.values())
        self.task_slices, start = {}, 0
        for task, k in self.topk.items():
            self.task_slices[task], start = slice(start, start + k), start + k
        self._frames: deque[_Frame] = deque(maxlen=queue_len)  # index 0 = most recent
        self._dtype = self._anchor_dtype = torch.float32  # dtypes of the empty slots before the first push

    def __len__(self) -> int:
        return len(self._frames)

    def _match_batch(self, batch_size: int) -> None:
        """Shrink: keep the first ``batch_size`` rows (the streams that go on); growth: clear the bank."""
        if not self._frames or self._frames[0].t.shape[0] == batch_size:
            return
        if batch_size < self._frames[0].t.shape[0]:
            self._frames = deque((f.first_rows(batch_size) for f in self._frames), maxlen=self.queue_len)
        else:
            self._frames.clear()

    def reset(self, mask: Tensor) -> None:
        """Forget the memory of the batch elements where ``mask`` (B,) is True (scene start)."""
        self._match_batch(mask.shape[0])
        for frame in self._frames:
            frame.valid = frame.valid & ~mask.to(frame.valid.device)

    def push(
        self,
        queries: dict[str, Tensor],
        anchors: dict[str, Tensor],
        scores: dict[str, Tensor],
        t: Tensor,
        timestamp: Tensor,
        ego2global: Tensor,
    ) -> None:
        """Store the top-k queries (B, N_task, C) and anchors (B, N_task, *shape) by scores (B, N_task) of a frame."""
        if self.mode == "off":
            return
        for name, given in (("queries", queries), ("anchors", anchors), ("scores", scores)):
            if set(given) != set(self.topk):
                raise ValueError(f"MemoryBank.push: {name} tasks {sorted(given)} != configured {sorted(self.topk)}")
        self._match_batch(t.shape[0])
        kept_q, kept_a = {}, {}
        for task, k in self.topk.items():
            if scores[task].shape[1] < k:
                raise ValueError(f"MemoryBank.push: task {task!r} has {scores[task].shape[1]} queries < topk={k}")
            if anchors[task].shape[2:] != self.anchor_shapes[task] or queries[task].shape[-1] != self.dim:
                raise ValueError(
                    f"MemoryBank.push: task {task!r} anchors {tuple(anchors[task].shape)} / queries "
                    f"{tuple(queries[task].shape)} do not match (B, N, {self.anchor_shapes[task]}) / "
                    f"(B, N, {self.dim})"
                )
            idx = scores[task].topk(k, dim=1).indices  # (B, k)
            kept_q[task] = _gather(queries[task], idx).detach()  # (B, k, C)
            kept_a[task] = _gather(anchors[task], idx).detach()  # (B, k, *shape)
        self._dtype = queries[next(iter(self.topk))].dtype
        self._anchor_dtype = anchors[next(iter(self.topk))].dtype
        self._frames.appendleft(
            _Frame(
                kept_q,
                kept_a,
                t.detach().float(),
                timestamp.double(),
                ego2global.double(),
                torch.ones(t.shape[0], dtype=torch.bool, device=t.device),
            )
        )

    def read(self, ego2global_cur: Tensor, timestamp_cur: Tensor) -> MemoryReadout | None:
        """The n slots as seen from the current frame (anchors moved into its ego frame); None when mode is off."""
        if self.mode == "off":
            return None
        self._match_batch(ego2global_cur.shape[0])
        slots = [self._read_slot(i, ego2global_cur.double(), timestamp_cur.double()) for i in range(self.queue_len)]
        valid = torch.stack([s["valid"] for s in slots], 1)  # (B, n)
        queries = torch.stack([s["queries"] for s in slots], 1)  # (B, n, K_total, C)
        queries = queries * valid[:, :, None, None].to(queries.dtype)
        return MemoryReadout(
            queries=queries.flatten(1, 2),
            t_hist=torch.stack([s["t"] for s in slots], 1),
            dk=torch.stack([s["dk"] for s in slots], 1),
            valid=valid.repeat_interleave(self.tokens_per_slot, dim=1),
            anchors={task: torch.stack([s["anchors"][task] for s in slots], 1) for task in self.topk},
        )

    def _read_slot(self, i: int, ego2global_cur: Tensor, timestamp_cur: Tensor) -> dict:
        if i >= len(self._frames):
            return self._empty_slot(ego2global_cur.shape[0], ego2global_cur.device)
        frame = self._frames[i]
        cur_from_hist = torch.linalg.inv(ego2global_cur) @ frame.ego2global  # (B, 4, 4)
        dt = timestamp_cur - frame.timestamp  # (B,) seconds
        anchors = {
            task: move_boxes(a, cur_from_hist, dt) if task in self.box_tasks else move_points(a, cur_from_hist)
            for task, a in frame.anchors.items()
        }
        queries = torch.cat([frame.queries[task] for task in self.topk], dim=1)  # (B, K_total, C)
        return {
            "queries": queries,
            "anchors": anchors,
            "t": frame.t,
            "dk": (dt / self.frame_interval).float(),
            "valid": frame.valid,
        }

    def _empty_slot(self, batch: int, device) -> dict:
        zeros = torch.zeros(batch, device=device)
        anchors = {
            task: torch.zeros(batch, k, *self.anchor_shapes[task], device=device, dtype=self._anchor_dtype)
            for task, k in self.topk.items()
        }
        queries = torch.zeros(batch, self.tokens_per_slot, self.dim, device=device, dtype=self._dtype)
        return {
            "queries": queries,
            "anchors": anchors,
            "t": zeros,
            "dk": zeros,
            "valid": torch.zeros(batch, dtype=torch.bool, device=device),
        }


def _gather(x: Tensor, idx: Tensor) -> Tensor:
    """x (B, N, *S), idx (B, k) -> (B, k, *S)."""
    index = idx.reshape(idx.shape + (1,) * (x.dim() - 2)).expand(*idx.shape, *x.shape[2:])
    return torch.gather(x, 1, index)
