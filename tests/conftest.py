"""Shared fixtures: a tiny synthetic world (+ its k-means anchors) generated once per session, and Hydra configs
composed with the compose API (lightning-hydra-template style) pointing at it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
# tiny world: 4 scenes (2 train / 1 val / 1 test) x 14 frames, 6 views of 32x64
TINY = {"scenes": 4, "frames": 14, "seed": 0, "rig": "nuscenes6", "image_size": (32, 64)}
TINY_COUNTS = {"agent": 8, "map": 6, "plan": 4, "path": 4, "traj": 4}


@pytest.fixture(scope="module")
def one_thread():
    """Tiny ops: one intra-op thread is faster (and less noisy) on the shared 2-core machine; a module opts in
    with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> dict[str, Path]:
    from united.anchors import build_anchors
    from united.data.synthetic import SyntheticSource, ensure_synthetic

    base = tmp_path_factory.mktemp("tiny")
    root = ensure_synthetic(base / "synthetic", workers=1, **TINY)
    anchors = base / "anchors"
    build_anchors(SyntheticSource(root), "train", TINY_COUNTS, anchors)
    return {"root": Path(root), "anchors": anchors}


def tiny_overrides(world: dict[str, Path], tmp_path: Path) -> list[str]:
    a = world["anchors"]
    return [
        f"data.source.root={world['root']}",
        f"data.prepare.scenes={TINY['scenes']}",
        f"data.prepare.frames={TINY['frames']}",
        f"data.image_hw=[{TINY['image_size'][0]},{TINY['image_size'][1]}]",
        "data.batch_size=2",
        "data.num_workers=0",
        f"anchors.files.agent={a}/agent.npy",
        f"anchors.files.map={a}/map.npy",
        f"anchors.files.plan={a}/plan.npy",
        "model.scheduler.warmup_steps=1",
        "trainer.max_epochs=1",
        "trainer.check_val_every_n_epoch=1",
        "trainer.limit_train_batches=2",
        "trainer.limit_val_batches=2",
        "trainer.limit_test_batches=2",
        "trainer.enable_model_summary=false",
        f"paths.log_dir={tmp_path / 'logs'}",
    ]


def compose_cfg(config_name: str, overrides: list[str], output_dir: Path) -> DictConfig:
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose(config_name, overrides=overrides, return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(output_dir)
        cfg.hydra.job.num = 0
        cfg.paths.output_dir = str(output_dir)  # literal: stays right after another test re-sets HydraConfig
    HydraConfig.instance().set_config(cfg)
    output_dir.mkdir(parents=True, exist_ok=True)
    return cfg


@pytest.fixture(scope="session")
def trained_run(tiny_world, tmp_path_factory) -> tuple[DictConfig, dict]:
    """One short training run (fit, test, baselines) shared by the tests that need a checkpoint."""
    from united.train import train

    tmp = tmp_path_factory.mktemp("trained")
    cfg = compose_cfg("train", tiny_overrides(tiny_world, tmp) + ["baselines=[constant_velocity,expert]"], tmp / "run")
    metrics = train(cfg)
    GlobalHydra.instance().clear()
    return cfg, metrics


@pytest.fixture
def make_cfg(tiny_world, tmp_path):
    """``make_cfg("train", [extra overrides])`` -> a composed config on the tiny world, output under tmp_path."""

    def make(config_name: str = "train", extra: list[str] | None = None, out: str = "run") -> DictConfig:
        return compose_cfg(config_name, tiny_overrides(tiny_world, tmp_path) + list(extra or []), tmp_path / out)

    yield make
    GlobalHydra.instance().clear()
