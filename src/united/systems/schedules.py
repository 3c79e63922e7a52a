"""Learning-rate schedules (per optimisation step)."""

from __future__ import annotations

import math

import torch


def warmup_cosine(
    optimizer: torch.optim.Optimizer,
    total_steps: int,
    warmup_steps: int = 500,
    min_lr_ratio: float = 1e-3,
    warmup_ratio: float = 1 / 3,
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up from ``warmup_ratio`` then cosine decay to ``min_lr_ratio`` (SparseDrive's schedule)."""
    warmup_steps = min(warmup_steps, max(total_steps // 10, 1))

    def factor(step: int) -> float:
        if step < warmup_steps:
            return warmup_ratio + (1 - warmup_ratio) * step / warmup_steps
        progress = min((step - warmup_steps) / max(total_steps - warmup_steps, 1), 1.0)
        return min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
