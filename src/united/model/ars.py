"""Anchor Refresh Strategy (ARS, Algorithm 1): DDIM for confident queries, re-noised anchor priors for the rest."""

from __future__ import annotations

import torch
from torch import Tensor

from united.model.diffusion import TruncatedDiffusion


class AnchorRefresh:
    """Algorithm 1 at one iteration, per task; all tensors live in the normalised diffusion space.

    Unlike DiffusionDet's box renewal (fresh N(0, I) boxes appended at the end), a refreshed query keeps its slot
    and is re-drawn around its own anchor prior a at the next level: N(sqrt(abar_{t-m}) a, (1 - abar_{t-m}) I).
    """

    def __init__(self, thresholds: dict[str, float]):
        """thresholds: task -> tau (conf/ars: the appendix's "Inference Details"); tau = 0 disables a task."""
        for task, tau in thresholds.items():
            if not 0.0 <= tau <= 1.0:
                raise ValueError(f"AnchorRefresh: threshold for task {task!r} must lie in [0, 1], got {tau}")
        self.thresholds = dict(thresholds)

    def threshold(self, task: str) -> float:
        if task not in self.thresholds:
            raise ValueError(f"AnchorRefresh: no threshold for task {task!r}; configured: {sorted(self.thresholds)}")
        return self.thresholds[task]

    def step(
        self,
        diffusion: TruncatedDiffusion,
        x_t: Tensor,
        x0_pred: Tensor,
        scores: Tensor,
        prior: Tensor,
        t: int,
        t_prev: int,
        task: str,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """x_t, x0_pred, prior (B, N, *D); scores (B, N) confidences -> x_{t_prev} (B, N, *D), refreshed (B, N).

        ``prior`` may omit the batch dimension (N, *D); it is broadcast to ``x_t``.
        """
        if scores.shape != x_t.shape[:2] or x0_pred.shape != x_t.shape:
            raise ValueError(
                f"AnchorRefresh.step({task!r}): x_t {tuple(x_t.shape)}, x0_pred {tuple(x0_pred.shape)} "
                f"and scores {tuple(scores.shape)} must agree on (B, N)"
            )
        tau = self.threshold(task)
        x_ddim = diffusion.step(x_t, x0_pred, t, t_prev)  # selective denoising (s > tau)
        refreshed = scores <= tau if tau > 0 else torch.zeros_like(scores, dtype=torch.bool)  # tau = 0 disables ARS
        prior = prior.expand_as(x_t)
        if t_prev < 0:  # the clean level: a refreshed query returns its prior itself
            x_refresh = prior
        else:  # anchor-based distribution refresh: a_{t-m} ~ N(sqrt(abar) a, (1 - abar) I)
            noise = torch.randn(x_t.shape, generator=generator, device=x_t.device, dtype=x_t.dtype)
            x_refresh = diffusion.add_noise(prior, noise, t_prev)
        per_query = refreshed.reshape(refreshed.shape + (1,) * (x_t.dim() - 2))  # (B, N, 1, ...)
        return torch.where(per_query, x_refresh, x_ddim), refreshed
