"""Build the objects named in the config (``hydra.utils.instantiate`` lives only here and in the entry points)."""

from __future__ import annotations

import copy
import functools
import logging
from collections.abc import Sequence

import hydra
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from lightning.pytorch import Callback
from lightning.pytorch.loggers import Logger
from omegaconf import DictConfig, OmegaConf, open_dict

from united.model import UniTeD
from united.utils.checkpoint import CONF_DIR

log = logging.getLogger(__name__)


def _instantiate_group(cfg: DictConfig | None, what: str) -> list:
    if not cfg:
        return []
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"config group '{what}' must be a mapping of named objects, got {type(cfg).__name__}")
    objects = []
    for name, node in cfg.items():
        if isinstance(node, DictConfig) and "_target_" in node:
            log.info("Instantiating %s '%s' <%s>", what, name, node._target_)
            objects.append(hydra.utils.instantiate(node))
    return objects


def instantiate_callbacks(cfg: DictConfig | None) -> list[Callback]:
    return _instantiate_group(cfg, "callbacks")


def instantiate_loggers(cfg: DictConfig | None) -> list[Logger]:
    return _instantiate_group(cfg, "logger")


@functools.cache
def _network_config(net: str, overrides: tuple[str, ...]) -> dict:
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("train", overrides=[f"model/net={net}", *overrides])
    GlobalHydra.instance().clear()
    node = cfg.model.net
    with open_dict(node):
        del node.anchors  # file paths under the run's root: the callers pass their own anchors
    return OmegaConf.to_container(node, resolve=True)


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def network_config(net: str = "cpu", overrides: Sequence[str] = ()) -> dict:
    """The arguments of the network of conf/model/net/<net>.yaml as ``python -m united.train model/net=<net>
    [overrides]`` composes them, resolved, without its anchor files: for code that builds its parts (tests)."""
    return copy.deepcopy(_network_config(net, tuple(overrides)))


def build_network(anchors: dict, net: str = "cpu", overrides: Sequence[str] = (), **kwargs):
    """The UniTeD network of `network_config(net, overrides)` on the given ``anchors`` (task -> array or file), for
    code outside the entry points (tests, benchmarks); ``kwargs`` are merged into its arguments (dicts key by key)."""
    config = _merge(network_config(net, overrides), kwargs)
    del config["_target_"], config["_convert_"]  # united.model.UniTeD, built here with the caller's anchors
    built = {k: hydra.utils.instantiate(v) if isinstance(v, dict) and "_target_" in v else v for k, v in config.items()}
    return UniTeD(anchors=anchors, **built)
