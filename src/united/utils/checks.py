"""Fail loudly instead of training on garbage."""

from __future__ import annotations

import torch


class NonFiniteLossError(FloatingPointError):
    pass


def check_finite_losses(losses: dict[str, torch.Tensor], step: int) -> None:
    """Raise naming the step and every loss term that is NaN or infinite."""
    bad = [name for name, value in losses.items() if not torch.isfinite(value.detach()).all()]
    if bad:
        values = ", ".join(f"{name}={losses[name].detach().float().mean().item()}" for name in bad)
        raise NonFiniteLossError(f"non-finite loss at step {step}: {values}")
