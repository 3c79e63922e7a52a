"""Checkpoints are data, never code.

Every ``.ckpt`` carries the resolved run config (``united_config``). A checkpoint is read by one loader,
:func:`read_checkpoint`: local files only, ``weights_only=True``. Before the config stored inside is used to rebuild
the system, :func:`stored_config` checks its shape and that every ``_target_`` in it is one the project's own
``conf/`` tree names at that key: the stored config contributes values, never callables (Hydra's own blocklist stops
``os.system``, not ``builtins.open`` or ``numpy.savetxt``)."""

from __future__ import annotations

import functools
import pickle
import re
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

CONF_DIR = Path(__file__).resolve().parents[3] / "conf"
# Config nodes that change the network's structure or behaviour: a checkpoint of another paradigm is refused.
STRUCTURAL_KEYS = ("paradigm", "memory.mode", "model._target_", "model.net.planning_flavour")
_INTERPOLATION = re.compile(r"^\$\{([\w.]+)\}$")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file."""


class CheckpointMismatchError(CheckpointError):
    pass


class UnsafeCheckpointError(CheckpointError):
    """A checkpoint (or a checkpoint path) that would make loading run code or fetch from elsewhere."""


def _is_url(path: str | Path) -> bool:
    return isinstance(path, str) and re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*://", path) is not None


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint at the local file ``path``, loaded with ``weights_only=True`` (tensors and plain data only)."""
    if _is_url(path):
        raise UnsafeCheckpointError(f"checkpoint {path} is a URL: only local files are loaded (download it first)")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found (not a file): {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes)")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's own text advises weights_only=False, i.e. running the file's code: not repeated here
        found = re.search(r"GLOBAL (\S+)", str(err))
        if found:
            raise UnsafeCheckpointError(
                f"checkpoint {path} refused: it holds the Python object {found.group(1)}, "
                "and loading it could run code; a checkpoint holds tensors and plain data "
                "only"
            ) from None
        raise CheckpointError(
            f"checkpoint {path} is not a readable checkpoint (not a torch.save archive of "
            "tensors and plain data; corrupted or another format)"
        ) from None
    except Exception as err:  # random bytes can fail anywhere in the unpickler (a KeyError of its memo, ...)
        reason = (str(err).splitlines() or [""])[0]
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted ({type(err).__name__}: {reason})") from None
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(f"checkpoint {path} holds no 'state_dict' mapping: not a Lightning checkpoint")
    return checkpoint


# ---------------------------------------------------------------- what conf/ allows
def _conf_placements() -> list[tuple[str, Any]]:
    """(package, content) of every YAML file of ``conf/``: the global key each file's content is placed at."""
    placements = []
    for file in sorted(CONF_DIR.rglob("*.yaml")):
        header = re.match(r"#\s*@package\s+(\S+)", file.read_text())
        group = file.parent.relative_to(CONF_DIR).as_posix().replace("/", ".")
        package = header.group(1) if header else ("" if group == "." else group)
        content = OmegaConf.to_container(OmegaConf.load(file), resolve=False) or {}
        placements.append(("" if package == "_global_" else package, content))
    return placements


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _walk(node: Any, prefix: str, targets: dict[str, set[str]], links: dict[str, set[str]]) -> None:
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "_target_" and isinstance(value, str):
                targets.setdefault(prefix, set()).add(value)
            elif key != "defaults":
                _walk(value, _join(prefix, str(key)), targets, links)
    elif isinstance(node, list):
        for value in node:
            _walk(value, prefix, targets, links)
    elif isinstance(node, str) and (found := _INTERPOLATION.match(node)):
        links.setdefault(prefix, set()).add(found.group(1))


@functools.cache
def allowed_targets() -> dict[str, frozenset[str]]:
    """Key path -> the ``_target_`` values ``conf/`` places there, literally or through a whole-node interpolation
    (``backbone: ${backbone}`` places the backbone group's targets under ``model.net.backbone``)."""
    targets: dict[str, set[str]] = {}
    links: dict[str, set[str]] = {}
    for package, content in _conf_placements():
        _walk(content, package, targets, links)
    changed = True
    while changed:  # interpolations may chain: follow them until nothing new is placed
        changed = False
        for dest, sources in links.items():
            for source in sources:
                for path, names in list(targets.items()):
                    if path == source or path.startswith(source + "."):
                        placed = targets.setdefault(dest + path[len(source) :], set())
                        if not names <= placed:
                            placed |= names
                            changed = True
    return {path: frozenset(names) for path, names in targets.items()}


# ---------------------------------------------------------------- the stored config
def _check_plain(node: Any, key: str, path: Path) -> None:
    """Plain data only: mappings with string keys, lists, strings, numbers, booleans, null; no interpolations."""
    where = key or "<root>"
    if isinstance(node, dict):
        for k, value in node.items():
            if not isinstance(k, str):
                raise UnsafeCheckpointError(f"checkpoint {path}: united_config key {k!r} under {where} is not a string")
            _check_plain(value, _join(key, k), path)
    elif isinstance(node, (list, tuple)):
        for i, value in enumerate(node):
            _check_plain(value, f"{key}[{i}]", path)
    elif isinstance(node, str):
        if "${" in node:  # a resolved config has none; a resolver would run at access
            raise UnsafeCheckpointError(f"checkpoint {path}: united_config.{where} holds an interpolation {node!r}")
    elif node is not None and not isinstance(node, (bool, int, float)):
        raise UnsafeCheckpointError(
            f"checkpoint {path}: united_config.{where} is a {type(node).__name__}, not plain config data"
        )


def _check_targets(node: Any, key: str, path: Path, allowed: dict[str, frozenset[str]]) -> None:
    if isinstance(node, dict):
        for k, value in node.items():
            if k == "_target_" and (not isinstance(value, str) or value not in allowed.get(key, ())):
                raise UnsafeCheckpointError(
                    f"checkpoint {path} refused: united_config.{_join(key, k)} = {value!r} is not a target that "
                    f"the project's conf/ tree names at '{key or '<root>'}' (a stored config contributes values, "
                    "never callables)"
                )
            _check_targets(value, _join(key, k), path, allowed)
    elif isinstance(node, (list, tuple)):
        for value in node:
            _check_targets(value, key, path, allowed)


def united_config(checkpoint: dict, path: str | Path) -> dict:
    """The checkpoint's ``united_config`` as plain data (refused otherwise), as values to compare."""
    stored = checkpoint.get("united_config")
    if stored is None:
        raise CheckpointMismatchError(
            f"checkpoint {path} carries no 'united_config' (it was not written by united.train), so the model it "
            "holds is unknown"
        )
    if not isinstance(stored, dict):
        raise CheckpointMismatchError(f"checkpoint {path}: united_config is a {type(stored).__name__}, not a mapping")
    _check_plain(stored, "", Path(path))
    return stored


# ---------------------------------------------------------------- checkpoints of earlier versions
RETIRED_PRESET_TARGET = "united.model.UniTeD.from_preset"  # the Python size registry, now conf/model/net/*.yaml
PRESET_SIZE_KEYS = ("dim", "num_blocks", "num_heads", "num_levels", "memory_topk", "decoder")


def _net_file(name: str, path: Path) -> dict:
    """conf/model/net/<name>.yaml with the files of its defaults list merged under it."""
    file = CONF_DIR / "model" / "net" / f"{name}.yaml"
    if not file.is_file():
        raise CheckpointMismatchError(f"checkpoint {path}: model.net.name={name!r} names no conf/model/net/ file")
    node = OmegaConf.load(file)
    parents = [_net_file(entry, path) for entry in node.pop("defaults", []) if entry != "_self_"]
    return OmegaConf.to_container(OmegaConf.merge(*parents, node), resolve=False)


def _upgrade_preset_net(stored: dict, path: Path) -> dict:
    """A config stored before the size presets moved to conf/ names ``UniTeD.from_preset`` with ``name`` (cpu |
    paper) and only the keys the run set: the preset's sizes, today in conf/model/net/<name>.yaml with the same
    values, fill in the rest, so the same network (same parameter names) is rebuilt."""
    net = stored.get("model", {}).get("net")
    if not isinstance(net, dict) or net.get("_target_") != RETIRED_PRESET_TARGET:
        return stored
    net = dict(net)
    preset = _net_file(str(net.pop("name", None)), path)
    memory = dict(net.get("memory") or {})
    topk = memory.pop("topk", None)  # the registry kept the top-k inside the memory options
    net["memory"] = memory
    for key in PRESET_SIZE_KEYS:
        if isinstance(preset[key], dict):
            net[key] = {**preset[key], **(topk if key == "memory_topk" and topk else {}), **net.get(key, {})}
        else:
            net.setdefault(key, preset[key])
    net["_target_"] = preset["_target_"]
    return {**stored, "model": {**stored["model"], "net": net}}


# network options added after checkpoints were written -> how those checkpoints behave (what they were trained with):
# a frozen record of the values when each option was added, not a second home of today's conf/model/net values;
# normalizer and loss_weights were Python defaults before, and a stored mapping held overrides of them
ADDED_NET_OPTIONS = {
    "ego_status": "full",
    "ego_dropout": 0.0,
    "unroll_prob": 0.0,
    "normalizer": {
        "bev_range": [-50.0, 50.0, -50.0, 50.0],
        "z_range": [-5.0, 5.0],
        "size_range": [0.1, 20.0],
        "vel_max": 20.0,
        "map_range": [-30.0, 30.0, -15.0, 15.0],
        "plan_range": [-1.2, 55.7, -20.0, 26.0],
        "path_range": [-2.0, 22.0, -20.0, 20.0],
    },
    "loss_weights": {
        "det/cls": 2.0,
        "det/box": 0.25,
        "det/cns": 1.0,
        "det/yns": 1.0,
        "map/cls": 1.0,
        "map/pts": 10.0,
        "motion/cls": 0.2,
        "motion/reg": 0.2,
        "plan/cls": 0.5,
        "plan/reg": 1.0,
    },
}


def _add_new_options(stored: dict) -> dict:
    net = stored.get("model", {}).get("net")
    if not isinstance(net, dict):
        return stored
    added = {
        key: {**value, **(net.get(key) or {})} if isinstance(value, dict) else net.get(key, value)
        for key, value in ADDED_NET_OPTIONS.items()
    }
    return {**stored, "model": {**stored["model"], "net": {**net, **added}}}


def stored_config(checkpoint: dict, path: str | Path) -> DictConfig:
    """The checkpoint's ``united_config``, refused unless it is plain data whose ``model`` node has the shape and
    every ``_target_`` only a value that ``conf/`` gives that key: what the system is rebuilt from."""
    stored = _add_new_options(_upgrade_preset_net(united_config(checkpoint, path), Path(path)))
    _check_targets(stored, "", Path(path), allowed_targets())
    cfg = OmegaConf.create(stored)
    for key in ("model", "model.net"):
        node = OmegaConf.select(cfg, key)
        if not isinstance(node, DictConfig) or "_target_" not in node:
            raise CheckpointMismatchError(f"checkpoint {path}: united_config.{key} is missing or names no _target_")
    return cfg


# ---------------------------------------------------------------- using it
def _select(cfg: Any, key: str) -> Any:
    return OmegaConf.select(OmegaConf.create(cfg) if not isinstance(cfg, DictConfig) else cfg, key)


def check_compatible(stored: DictConfig, current: DictConfig, path: str | Path) -> None:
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
            f"{' ...' if len(result.unexpected_keys) > 10 else ''}"
        )


def stored_anchors(checkpoint: dict, cfg: DictConfig) -> dict[str, torch.Tensor]:
    """The anchor priors the network was trained with, from its buffers (``net.anchor_<task>``): the stored config
    names them by files of the training machine, which a copied checkpoint must not need."""
    state = checkpoint["state_dict"]
    return {task: state[f"net.anchor_{task}"] for task in cfg.model.net.anchors if f"net.anchor_{task}" in state}


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> tuple[torch.nn.Module, DictConfig]:
    """Rebuild the system a checkpoint was trained as and load its weights; returns ``(system, cfg)``.

    Needs no file but the checkpoint (the anchors come from its state dict, no pretrained backbone is fetched).
    ``system.net`` is the UniTeD network (``system.net.predict(batch)``); ``cfg`` is the resolved run config."""
    checkpoint = read_checkpoint(path)
    cfg = stored_config(checkpoint, path)
    cfg.model.net.backbone.pretrained = False  # the checkpoint's weights replace the initialisation: fetch none
    net = hydra.utils.instantiate(cfg.model.net, anchors=stored_anchors(checkpoint, cfg))
    system = hydra.utils.instantiate(cfg.model, net=net)
    system.run_config = OmegaConf.to_container(cfg)
    load_weights(system, checkpoint, path)
    return system.to(map_location).eval(), cfg
