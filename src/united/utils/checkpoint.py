"""Checkpoints that describe themselves: the resolved run config travels inside every ``.ckpt``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

# Config nodes that change the network's structure or behaviour: a checkpoint of another paradigm is refused.
STRUCTURAL_KEYS = ("paradigm", "memory.mode", "model._target_", "model.net.planning_flavour")


class CheckpointMismatchError(RuntimeError):
    pass


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load with ``weights_only=True``: a checkpoint from an unknown source cannot run code."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return torch.load(path, map_location="cpu", weights_only=True)


def _select(cfg: Any, key: str) -> Any:
    return OmegaConf.select(OmegaConf.create(cfg) if not isinstance(cfg, DictConfig) else cfg, key)


def check_compatible(stored: dict, current: DictConfig, path: str | Path) -> None:
    diffs = []
    for key in STRUCTURAL_KEYS:
        a, b = _select(stored, key), _select(current, key)
        a = OmegaConf.to_container(a) if isinstance(a, DictConfig) else a
        b = OmegaConf.to_container(b, resolve=True) if isinstance(b, DictConfig) else b
        if a != b:
            diffs.append(f"{key}: checkpoint={a!r} config={b!r}")
    if diffs:
        raise CheckpointMismatchError(f"checkpoint {path} was trained with a different setup:\n  " + "\n  ".join(diffs))


def load_weights(system: torch.nn.Module, checkpoint: dict, path: str | Path) -> None:
    result = system.load_state_dict(checkpoint["state_dict"], strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise CheckpointMismatchError(
            f"checkpoint {path} does not fit this model: missing keys {result.missing_keys[:10]}"
            f"{' ...' if len(result.missing_keys) > 10 else ''}, unexpected keys {result.unexpected_keys[:10]}"
            f"{' ...' if len(result.unexpected_keys) > 10 else ''}")


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> tuple[torch.nn.Module, DictConfig]:
    """Rebuild the system a checkpoint was trained as and load its weights; returns ``(system, cfg)``.

    ``system.net`` is the UniTeD network (``system.net.predict(batch)``); ``cfg`` is the resolved run config."""
    checkpoint = read_checkpoint(path)
    stored = checkpoint.get("united_config")
    if stored is None:
        raise CheckpointMismatchError(f"checkpoint {path} carries no 'united_config' (not written by united.train)")
    cfg = OmegaConf.create(stored)
    system = hydra.utils.instantiate(cfg.model)
    system.run_config = stored
    load_weights(system, checkpoint, path)
    return system.to(map_location).eval(), cfg
