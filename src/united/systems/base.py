"""The shared LightningModule: one UniTeD network, streaming evaluation, and a flavour-specific metric set.

A flavour (NAVSIM, Bench2Drive, nuScenes) only says which metrics it keeps and how a prediction feeds them;
training, streaming memory, optimisation, seeding and checkpoint metadata are written once, here."""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Any

import lightning as L
import torch
from torch import nn

from united.utils.checks import check_finite_losses


def seed_from(*key) -> None:
    """Seed torch's global generator from a key, ``(seed, step, rank)`` for a training step and ``(seed, stage,
    rank)`` for an evaluation pass: what a step or a pass draws never depends on what ran before it."""
    torch.manual_seed(zlib.crc32(":".join(map(str, key)).encode()))


class DrivingSystem(L.LightningModule):
    # the metric whose keys are logged without a prefix (``val/pdms``); the others log as ``val/<name>/<key>``
    primary_metric = ""

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        backbone_lr_mult: float = 0.5,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.net = net
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.backbone_lr_mult = backbone_lr_mult
        self.seed = seed
        self.val_metrics = self.build_metrics()
        self.test_metrics = self.build_metrics()
        self.memory = None  # the streaming memory bank of the evaluation loop
        self.submission: dict[str, list] = {}  # token -> planned trajectory of the last evaluation
        self.run_config: dict | None = None  # resolved Hydra config, stored in every checkpoint

    # ---------------------------------------------------------------- flavour hooks
    def build_metrics(self) -> nn.ModuleDict:
        raise NotImplementedError

    def update_metrics(self, metrics: nn.ModuleDict, batch: dict, pred: dict, stage: str) -> None:
        raise NotImplementedError

    def on_evaluation_start(self) -> None:
        """Per-flavour state of one evaluation pass (called at the start of every val/test epoch)."""

    def record_plans(self, tokens: list[str], trajectories) -> None:
        self.submission.update({t: traj.tolist() for t, traj in zip(tokens, trajectories)})

    # ---------------------------------------------------------------- training
    def forward(self, batch: dict, memory=None) -> dict:
        return self.net.predict(batch, memory=memory)

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # Noise levels, diffusion noise and dropout: a run resumed from a checkpoint continues bit-identically on CPU.
        seed_from(self.seed, self.global_step, self.global_rank)

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        losses = self.net(batch)
        check_finite_losses(losses, self.global_step)
        batch_size = batch["img"].shape[0]
        for name, value in losses.items():
            self.log(
                f"train/{name}", value, batch_size=batch_size, prog_bar=name == "loss", on_step=True, on_epoch=True
            )
        return losses["loss"]

    # ---------------------------------------------------------------- streaming evaluation
    def _stream(self, batch: dict) -> dict:
        """Predict carrying the memory bank across consecutive batches (reset per slot at scene_start)."""
        pred = self.net.predict(batch, memory=self.memory)
        self.memory = pred.get("memory")
        return widen(pred)

    def _start_evaluation(self, stage: str) -> None:
        seed_from(self.seed, stage, self.global_rank)  # `united.eval` on a checkpoint reprints its training run
        self.memory = None
        self.submission = {}
        self.on_evaluation_start()

    def on_validation_epoch_start(self) -> None:
        self._start_evaluation("val")

    def on_test_epoch_start(self) -> None:
        self._start_evaluation("test")

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self.update_metrics(self.val_metrics, batch, self._stream(batch), "val")

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self.update_metrics(self.test_metrics, batch, self._stream(batch), "test")

    def _log_collection(self, metrics: nn.ModuleDict, stage: str) -> None:
        values = {}
        for name, metric in metrics.items():  # each metric computes a dict of named scalars (synced under DDP)
            prefix = f"{stage}/" if name == self.primary_metric else f"{stage}/{name}/"
            values.update({prefix + k: float(v) for k, v in metric.compute().items()})
            metric.reset()
        self.log_dict(values, sync_dist=False)

    def on_validation_epoch_end(self) -> None:
        self._log_collection(self.val_metrics, "val")

    def on_test_epoch_end(self) -> None:
        self._log_collection(self.test_metrics, "test")

    # ---------------------------------------------------------------- optimisation
    def configure_optimizers(self) -> dict:
        backbone = [p for n, p in self.net.named_parameters() if p.requires_grad and n.startswith("backbone.")]
        rest = [p for n, p in self.net.named_parameters() if p.requires_grad and not n.startswith("backbone.")]
        optimizer = self.optimizer_factory(
            params=[{"params": rest}, {"params": backbone, "lr_mult": self.backbone_lr_mult}]
        )
        base_lr = optimizer.param_groups[0]["lr"]
        for group in optimizer.param_groups:
            group["lr"] = base_lr * group.get("lr_mult", 1.0)
            group["initial_lr"] = group["lr"]
        if self.scheduler_factory is None:
            return {"optimizer": optimizer}
        scheduler = self.scheduler_factory(
            optimizer=optimizer, total_steps=int(self.trainer.estimated_stepping_batches)
        )
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    # ---------------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["united_config"] = self.run_config


def widen(pred):
    """The prediction's bf16/fp16 tensors (a mixed-precision run's heads) as fp32 for the metrics, recursively."""
    if isinstance(pred, torch.Tensor):
        return pred.float() if pred.dtype in (torch.bfloat16, torch.float16) else pred
    if isinstance(pred, dict):
        return {k: widen(v) for k, v in pred.items()}
    return pred
