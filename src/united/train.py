"""Train (and evaluate) UniTeD: ``python -m united.train [+experiment=navsim_v1] [overrides]``.

The embedded default trains the CPU preset on the synthetic world (generated on first use), evaluates it on
the synthetic val split and prints its metrics next to the constant-velocity and expert planners."""

from __future__ import annotations

import logging
import os
import warnings

import hydra
import lightning as L
from omegaconf import DictConfig

from united.runtime import build_datamodule, build_system, build_trainer, claim_run_dir, evaluate_baselines, finish_run
from united.utils.checkpoint import check_compatible, read_checkpoint, united_config
from united.utils.records import format_table, to_float_dict, write_metrics

log = logging.getLogger(__name__)


def train(cfg: DictConfig) -> dict[str, float]:
    L.seed_everything(cfg.seed, workers=True)
    # ClipDataModule stores where its train loader is and resumes it mid-epoch (ResumableLoader); Lightning's
    # warning that it cannot looks for that state on the loader only
    warnings.filterwarnings("ignore", "You're resuming from a checkpoint that ended before the epoch ended")
    resume = cfg.get("ckpt_path")
    if resume:  # our loader first (a local file, tensors and plain data only), then Lightning's, also weights-only
        check_compatible(united_config(read_checkpoint(resume), resume), cfg, resume)
    claim_run_dir(cfg)
    datamodule = build_datamodule(cfg)  # fails at once, naming the path, when the dataset is missing
    system = build_system(cfg)
    trainer = build_trainer(cfg)
    try:
        trainer.fit(system, datamodule=datamodule, ckpt_path=resume, weights_only=True)
        if not trainer.fast_dev_run and not any(k.startswith("val/") for k in trainer.callback_metrics):
            # the fit ended before its scheduled validation (trainer.max_steps, a user max_time): validate now
            trainer.validate(system, datamodule=datamodule)
        metrics = to_float_dict(trainer.callback_metrics)
        if cfg.get("test") and not trainer.fast_dev_run:
            best = getattr(trainer.checkpoint_callback, "best_model_path", "")
            trainer.test(system, datamodule=datamodule, ckpt_path=best or None, weights_only=True)
            metrics.update(to_float_dict(trainer.callback_metrics))
    finally:
        finish_run()
    if trainer.is_global_zero:
        report(cfg, metrics, datamodule)
    return metrics


def report(cfg: DictConfig, metrics: dict[str, float], datamodule) -> None:
    """Print the model's validation metrics beside the baseline planners and write metrics.json."""
    model_val = {k.removeprefix("val/"): v for k, v in metrics.items() if k.startswith("val/")}
    columns = {"UniTeD (val)": model_val}
    for name, scores in evaluate_baselines(cfg, datamodule, split="val").items():
        columns[name] = scores
        metrics.update({f"baseline/{name}/{k}": v for k, v in scores.items()})
    if model_val:
        print(format_table(columns))
    out = write_metrics(cfg.paths.output_dir, metrics)
    print(f"metrics written to {out}")


@hydra.main(version_base="1.3", config_path="../../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    metrics = train(cfg)
    return metrics.get(cfg.get("optimized_metric"))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
