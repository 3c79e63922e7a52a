"""The config tree composes as documented: every paradigm and experiment, and sweep keys reach the objects."""

from __future__ import annotations

import hydra
import pytest

from tests.conftest import CONF, compose_cfg

PARADIGMS = sorted(p.stem for p in (CONF / "paradigm").glob("*.yaml"))
EXPERIMENTS = {  # name -> (system, net preset, cameras, history frames)
    "navsim_v1": ("NavsimSystem", "paper", 8, 3), "navsim_v2": ("NavsimSystem", "paper", 8, 3),
    "bench2drive": ("Bench2DriveSystem", "paper", 6, 3), "nuscenes": ("NuScenesSystem", "paper", 6, 3),
    "synthetic": ("NavsimSystem", "paper", 8, 3),
}


def test_every_paper_table_id_has_a_paradigm_preset():
    assert set(PARADIGMS) == {"unitd", "t4_id0", "t4_id1", "t4_id2", "t4_id3", "t5_id0", "t5_id1", "t5_id2",
                              "t5_id3", "t6_id0"}


@pytest.mark.parametrize("name", PARADIGMS)
def test_paradigm_presets_compose(name, tmp_path):
    cfg = compose_cfg("train", [f"paradigm={name}"], tmp_path)
    assert cfg.paradigm.name == name
    assert cfg.memory.mode in ("off", "raw", "ttm")  # a bare `off` in YAML would be the boolean False
    assert cfg.paradigm.layout in ("unified", "separate")
    assert {cfg.paradigm.perception, cfg.paradigm.planning} <= {"diffusion", "regression"}


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_experiments_hold_the_paper_settings(name, tmp_path):
    system, preset, cameras, n_hist = EXPERIMENTS[name]
    cfg = compose_cfg("train", [f"+experiment={name}"], tmp_path)
    assert cfg.model._target_.endswith(system) and cfg.model.net.name == preset
    assert cfg.model.net.num_views == cameras and cfg.data.n_hist == n_hist == cfg.memory.queue_len
    assert list(cfg.data.image_hw) == [352, 640] and cfg.data.batch_size == 64 and cfg.trainer.max_epochs == 100
    assert cfg.backbone.name == "resnet34" and cfg.model.optimizer.lr == pytest.approx(4e-4)
    assert (cfg.diffusion.train_trunc, cfg.diffusion.infer_start, cfg.diffusion.inference_steps) == (50, 8, 2)
    assert (cfg.ars.detection, cfg.ars.map, cfg.ars.motion, cfg.ars.planning) == (0.30, 0.45, 0.30, 0.30)


def test_unknown_experiment_lists_the_choices(tmp_path):
    with pytest.raises(Exception, match=r"(?s)navsim_v1.*nuscenes"):
        compose_cfg("train", ["+experiment=navsim_v3"], tmp_path)


def test_sweep_keys_reach_the_network(tiny_world, make_cfg):
    cfg = make_cfg("train", ["ars.planning=0.2", "diffusion.inference_steps=5", "memory=raw",
                             "model.net.refine_from=sample"])
    net = hydra.utils.instantiate(cfg.model.net)
    assert net.ars.thresholds["plan"] == pytest.approx(0.2) and net.ars.thresholds["agent"] == pytest.approx(0.3)
    assert net.diffusion.timesteps == [16, 12, 8, 4, 0] and net.memory_mode == "raw" and net.refine_from == "sample"
    off = hydra.utils.instantiate(make_cfg("train", ["ars=off"]).model.net)
    assert set(off.ars.thresholds.values()) == {0.0}
