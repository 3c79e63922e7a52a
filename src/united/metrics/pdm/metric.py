"""torchmetrics wrapper: DDP-safe dataset means of PDM results.

Tokens are de-duplicated per process (a set of seen tokens); duplicates across ranks are prevented by
the scene-sharded sampler, which gives every scene to exactly one rank."""

from __future__ import annotations

import math

import torch
from torchmetrics import Metric

from .scorer import VERSIONS, PDMResult


class PDMSMetric(Metric):
    """``update(tokens, results)`` with PDMResult (or dicts); ``compute()`` -> {name: dataset mean}."""

    full_state_update = False

    def __init__(self, version: str = "v1", **kwargs):
        super().__init__(**kwargs)
        if version not in VERSIONS:
            raise ValueError(f"PDMSMetric: unknown version {version!r}, expected one of {VERSIONS}")
        self.version = version
        self.names = PDMResult.metric_names(version)
        for name in self.names:  # per metric: sum and count of the non-NaN values (EC can be NaN)
            self.add_state(f"{name}_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
            self.add_state(f"{name}_count", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.seen: set[str] = set()

    def update(self, tokens: list[str], results: list[PDMResult | dict]) -> None:
        if len(tokens) != len(results):
            raise ValueError(f"PDMSMetric.update: {len(tokens)} tokens but {len(results)} results")
        for token, result in zip(tokens, results):
            if token in self.seen:
                continue
            self.seen.add(token)
            row = result.as_dict() if isinstance(result, PDMResult) else result
            for name in self.names:
                value = float(row[name])
                if not math.isnan(value):
                    setattr(self, f"{name}_sum", getattr(self, f"{name}_sum") + value)
                    setattr(self, f"{name}_count", getattr(self, f"{name}_count") + 1)

    def compute(self) -> dict[str, torch.Tensor]:
        key = {"score": "pdms" if self.version == "v1" else "epdms"}
        return {key.get(n, n): getattr(self, f"{n}_sum") / getattr(self, f"{n}_count").clamp(min=1) for n in self.names}

    def reset(self) -> None:
        super().reset()
        self.seen = set()
