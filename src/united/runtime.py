"""The edges where configs become objects, shared by ``united.train``, ``united.eval`` and notebooks."""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import hydra
import lightning as L
from lightning.pytorch.callbacks import ProgressBar
from omegaconf import DictConfig, OmegaConf, open_dict

from united.data.schema import SchemaError
from united.utils.instantiate import instantiate_callbacks, instantiate_loggers

log = logging.getLogger(__name__)


def is_rank_zero() -> bool:
    return int(os.environ.get("LOCAL_RANK", 0)) == 0 and int(os.environ.get("NODE_RANK", 0)) == 0


class DatasetUnavailableError(RuntimeError):
    pass


def build_datamodule(cfg: DictConfig, stage: str = "fit") -> L.LightningDataModule:
    """Instantiate ``cfg.data``; on rank zero prepare (e.g. generate the synthetic world) and set it up now,
    so a missing dataset stops the run before any model is built."""
    log.info("Instantiating datamodule <%s>", cfg.data._target_)
    datamodule = hydra.utils.instantiate(cfg.data)
    if is_rank_zero():
        datamodule.prepare_data()
        try:
            datamodule.setup(stage)
        except (FileNotFoundError, SchemaError) as err:
            source = cfg.data.source
            raise DatasetUnavailableError(
                f"cannot read the dataset of {source._target_} at {source.get('root')}: {err}\n"
                "See data/README.md for where to download it, the expected layout and the environment "
                "variables (data.source.root=PATH also works)."
            ) from err
    return datamodule


class RunDirectoryError(RuntimeError):
    pass


def claim_run_dir(cfg: DictConfig) -> None:
    """A run directory holds one run: refuse one that already holds another run's checkpoints or metrics, unless
    this run resumes from it or ``overwrite=true`` (which removes them first)."""
    out = Path(cfg.paths.output_dir)
    previous = [
        p for p in (out / "checkpoints", out / "metrics.json") if p.is_file() or p.is_dir() and any(p.iterdir())
    ]
    resume = cfg.get("ckpt_path")
    if not previous or not is_rank_zero() or resume and Path(resume).resolve().is_relative_to(out.resolve()):
        return
    if not cfg.get("overwrite"):
        raise RunDirectoryError(
            f"run directory {out} already holds another run ({', '.join(p.name for p in previous)}): resume it with "
            f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}, pick another hydra.run.dir, or pass overwrite=true "
            "to replace it"
        )
    log.warning("overwrite=true: removing %s", ", ".join(map(str, previous)))
    for p in previous:
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


def resolved_config(cfg: DictConfig) -> dict:
    """The run's config with every interpolation resolved (Hydra's own node dropped), as stored in checkpoints."""
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return OmegaConf.to_container(cfg, resolve=True)


def build_system(cfg: DictConfig) -> L.LightningModule:
    log.info("Instantiating system <%s>", cfg.model._target_)
    system = hydra.utils.instantiate(cfg.model)
    system.run_config = resolved_config(cfg)
    return system


def build_trainer(cfg: DictConfig, with_callbacks: bool = True) -> L.Trainer:
    callbacks = instantiate_callbacks(cfg.get("callbacks")) if with_callbacks else []
    if not cfg.trainer.get("enable_progress_bar", True):  # Lightning refuses a progress-bar callback then
        callbacks = [c for c in callbacks if not isinstance(c, ProgressBar)]
    loggers = instantiate_loggers(cfg.get("logger"))
    log.info("Instantiating trainer <%s>", cfg.trainer._target_)
    return hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)


def evaluate_baselines(
    cfg: DictConfig, datamodule, split: str = "val", names: list[str] | None = None
) -> dict[str, dict[str, float]]:
    """PDM scores on ``split`` of the baseline planner agents ``names`` (default ``cfg.baselines``), in the model
    config's NAVSIM version."""
    from united.agents import build_agent
    from united.metrics.pdm.evaluate import evaluate_planner

    dataset = getattr(datamodule, f"{split}_set")
    version, workers = cfg.model.get("pdm_version", "v1"), cfg.model.get("score_workers") or 1
    return {
        name: evaluate_planner(build_agent(name), dataset, version=version, workers=workers)
        for name in (cfg.get("baselines") or [] if names is None else names)
    }


def finish_run() -> None:
    """Close a wandb run if one is open, so the next job of a multirun starts clean."""
    try:
        import wandb
    except ImportError:
        return
    if wandb.run is not None:
        wandb.finish()
