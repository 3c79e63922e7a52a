"""The GPU recipe's bf16 autocast (``trainer=gpu``: ``precision: bf16-mixed``) runs the whole model, exercised on
CPU where Lightning supports the same autocast: no op of the decoder, the sampler or the losses may refuse bf16 or
leave a non-finite loss, and the weights stay fp32 (autocast casts activations, not parameters)."""

from __future__ import annotations

import math

import torch

from united.train import train


def test_bf16_mixed_fast_dev_run(make_cfg):
    cfg = make_cfg("train", ["debug=fdr", "trainer.precision=bf16-mixed", "trainer.deterministic=false"])
    metrics = train(cfg)
    assert math.isfinite(metrics["train/loss_step"])
    assert math.isfinite(metrics["val/pdms"])


def test_bf16_autocast_keeps_fp32_weights_and_gradients(make_cfg):
    from united.runtime import build_datamodule, build_system

    cfg = make_cfg("train")
    system, datamodule = build_system(cfg), build_datamodule(cfg, stage="fit")
    batch = next(iter(datamodule.train_dataloader()))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = system.training_step(batch, 0)
    loss = loss["loss"] if isinstance(loss, dict) else loss
    loss.backward()
    params = [p for p in system.parameters() if p.requires_grad]
    grads = [p.grad for p in params if p.grad is not None]
    assert all(p.dtype == torch.float32 for p in params)
    assert torch.isfinite(loss.float())
    assert len(grads) > len(params) // 2 and all(bool(torch.isfinite(g).all()) for g in grads)
