"""Evaluate a checkpoint or a baseline planner: ``python -m united.eval +experiment=... ckpt_path=PATH``
or ``python -m united.eval agent=constant_velocity``. Writes ``metrics.json`` into the run directory."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import lightning as L
from omegaconf import DictConfig

from united.runtime import build_datamodule, build_system, build_trainer, evaluate_baselines, finish_run
from united.utils.checkpoint import check_compatible, load_weights, read_checkpoint, stored_config
from united.utils.records import format_table, to_float_dict, write_metrics

log = logging.getLogger(__name__)


def evaluate(cfg: DictConfig) -> dict[str, float]:
    L.seed_everything(cfg.seed, workers=True)
    stage = "validate" if cfg.split == "val" else "test"
    datamodule = build_datamodule(cfg, stage=stage)
    if cfg.get("agent"):
        scores = evaluate_baselines(cfg, datamodule, split=cfg.split, names=[cfg.agent])[cfg.agent]
        metrics, name = {f"{cfg.split}/{k}": v for k, v in scores.items()}, cfg.agent
    else:
        if not cfg.get("ckpt_path"):
            raise ValueError(
                "united.eval needs ckpt_path=PATH (a checkpoint) or agent=expert|constant_velocity|stationary"
            )
        checkpoint = read_checkpoint(cfg.ckpt_path)
        check_compatible(stored_config(checkpoint, cfg.ckpt_path), cfg, cfg.ckpt_path)
        cfg.backbone.pretrained = False  # the checkpoint's weights replace the initialisation: fetch none
        system = build_system(cfg)
        load_weights(system, checkpoint, cfg.ckpt_path)
        trainer = build_trainer(cfg, with_callbacks=False)
        try:
            run = trainer.validate if stage == "validate" else trainer.test
            run(system, datamodule=datamodule)
        finally:
            finish_run()
        metrics = to_float_dict(trainer.callback_metrics)
        name = "UniTeD"
    print(format_table({name: {k.split("/", 1)[-1]: v for k, v in metrics.items()}}))
    out = write_metrics(cfg.paths.output_dir, metrics)
    print(f"metrics written to {out}")
    if cfg.get("submission") and not cfg.get("agent"):
        print(f"submission written to {write_submission(system, cfg)}")
    return metrics


def write_submission(system, cfg: DictConfig) -> Path:
    """NAVSIM leaderboard file (token -> navsim Trajectory) of the model's plans on ``cfg.split``, in the layout of
    the config's NAVSIM version."""
    from united.data.navsim import write_navsim_submission

    path = Path(cfg.paths.output_dir) / "submission.pkl"
    write_navsim_submission(path, system.submission, version=cfg.model.get("pdm_version", "v1"))
    return path


@hydra.main(version_base="1.3", config_path="../../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
