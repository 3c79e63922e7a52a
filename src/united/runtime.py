"""The edges where configs become objects, shared by ``united.train``, ``united.eval`` and notebooks."""

from __future__ import annotations

import logging
import os

import hydra
import lightning as L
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
                "variables (data.source.root=PATH also works).") from err
    return datamodule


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
    loggers = instantiate_loggers(cfg.get("logger"))
    log.info("Instantiating trainer <%s>", cfg.trainer._target_)
    return hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)


def evaluate_baselines(cfg: DictConfig, datamodule, split: str = "val") -> dict[str, dict[str, float]]:
    """PDM scores of the baseline planners named in ``cfg.baselines`` on ``split``."""
    from united.evaluation import evaluate_planner

    return {name: evaluate_planner(name, datamodule, split=split, cfg=cfg) for name in cfg.get("baselines") or []}


def finish_run() -> None:
    """Close a wandb run if one is open, so the next job of a multirun starts clean."""
    try:
        import wandb
    except ImportError:
        return
    if wandb.run is not None:
        wandb.finish()
