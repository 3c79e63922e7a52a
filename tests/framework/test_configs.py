"""The config tree composes as documented: every paradigm and experiment, and sweep keys reach the objects."""

from __future__ import annotations

import hydra
import numpy as np
import pytest
from omegaconf import OmegaConf

from tests.conftest import CONF, compose_cfg

PARADIGMS = sorted(p.stem for p in (CONF / "paradigm").glob("*.yaml"))
# The paper's ablation rows as the built network must realise them: (layout, perception, planning, memory, ARS).
# Memory "raw" is a row's Memory Queue without TTM (Table 5: TTM "-" or not ticked); Table 4 gives memory and ARS no
# column: its rows keep the full model's (memory with TTM, ARS) where something diffuses, and Table 4 ID 2 is
# Table 5 ID 1 (the same numbers), so the regression rows take its raw queue and no ARS.
PAPER_ROWS = {
    "t4_id0": ("separate", "regression", "regression", "raw", False),  # Table 4 ID 0
    "t4_id1": ("separate", "regression", "diffusion", "ttm", True),  # Table 4 ID 1
    "t4_id2": ("unified", "regression", "regression", "raw", False),  # Table 4 ID 2 = Table 5 ID 1
    "t4_id3": ("unified", "regression", "diffusion", "ttm", True),  # Table 4 ID 3
    "t5_id0": ("unified", "regression", "regression", "off", False),  # Table 5 ID 0
    "t5_id1": ("unified", "regression", "regression", "raw", False),  # Table 5 ID 1 = Table 4 ID 2
    "t5_id2": ("unified", "diffusion", "diffusion", "off", True),  # Table 5 ID 2
    "t5_id3": ("unified", "diffusion", "diffusion", "raw", True),  # Table 5 ID 3
    "t6_id0": ("unified", "diffusion", "diffusion", "ttm", False),  # Table 6 ID 0
    "unitd": ("unified", "diffusion", "diffusion", "ttm", True),  # Table 4 ID 4 = Table 5 ID 4 = Table 6 ID 1
}
PAPER_TAU = {"agent": 0.30, "map": 0.45, "plan": 0.30}  # appendix "Inference Details"
EXPERIMENTS = {  # name -> (system, net config, cameras, history frames)
    "navsim_v1": ("NavsimSystem", "paper", 8, 3),
    "navsim_v2": ("NavsimSystem", "paper", 8, 3),
    "bench2drive": ("Bench2DriveSystem", "paper", 6, 3),
    "nuscenes": ("NuScenesSystem", "paper", 6, 3),
    "synthetic": ("NavsimSystem", "paper", 8, 3),
}


def test_every_paper_table_id_has_a_paradigm_preset():
    assert set(PARADIGMS) == {
        "unitd",
        "t4_id0",
        "t4_id1",
        "t4_id2",
        "t4_id3",
        "t5_id0",
        "t5_id1",
        "t5_id2",
        "t5_id3",
        "t6_id0",
    }


@pytest.mark.parametrize("name", PARADIGMS)
def test_paradigm_presets_compose(name, tmp_path):
    cfg = compose_cfg("train", [f"paradigm={name}"], tmp_path)
    assert cfg.paradigm.name == name
    assert cfg.memory.mode in ("off", "raw", "ttm")  # a bare `off` in YAML would be the boolean False
    assert cfg.paradigm.layout in ("unified", "separate")
    assert {cfg.paradigm.perception, cfg.paradigm.planning} <= {"diffusion", "regression"}


@pytest.fixture(scope="module")
def anchor_files(tmp_path_factory) -> list[str]:
    """Overrides pointing the anchors at small random files (any count fits the cpu preset's top-k)."""
    out, g = tmp_path_factory.mktemp("anchors"), np.random.default_rng(0)
    shapes = {"agent": (12, 11), "map": (6, 20, 2), "plan": (6, 8, 2)}
    for task, shape in shapes.items():
        np.save(out / f"{task}.npy", g.uniform(-10, 10, shape).astype(np.float32))
    return [f"anchors.files.{task}={out / task}.npy" for task in shapes]


@pytest.mark.parametrize("name", PARADIGMS)
def test_paradigm_presets_build_the_paper_rows(name, anchor_files, tmp_path):
    """Every conf/paradigm preset, composed and instantiated through Hydra, builds its paper row's network."""
    layout, perception, planning, memory, ars = PAPER_ROWS[name]
    cfg = compose_cfg("train", [f"paradigm={name}", *anchor_files], tmp_path)
    net = hydra.utils.instantiate(cfg.model.net)
    tasks = [list(d.tasks) for d in net.decoders]
    assert tasks == ([["agent", "map"], ["plan"]] if layout == "separate" else [["agent", "map", "plan"]])
    assert {len(d.blocks) for d in net.decoders} == {2}  # every decoder as deep as the cpu preset's unified one
    assert [net.diffused(t) for t in ("agent", "map", "plan")] == [perception == "diffusion"] * 2 + [
        planning == "diffusion"
    ]
    assert net.memory_mode == memory and (net.ttm is not None) == (memory == "ttm")
    assert all((b.cross_attn is not None) == (memory != "off") for d in net.decoders for b in d.blocks)
    assert net.ars.thresholds == pytest.approx(PAPER_TAU if ars else dict.fromkeys(PAPER_TAU, 0.0))
    if "diffusion" not in (perception, planning):
        assert net.schedule() == [(0, -1)]  # regression: one pass at t = 0


def test_identical_paper_rows_are_one_model(tmp_path):
    """Table 4 ID 2 and Table 5 ID 1 report the same numbers: their presets differ in nothing but the name."""

    def setup(name):
        cfg = OmegaConf.to_container(compose_cfg("train", [f"paradigm={name}"], tmp_path), resolve=False)
        del cfg["paradigm"]["name"], cfg["hydra"]
        return cfg

    assert setup("t4_id2") == setup("t5_id1")


# the appendix "Training Objective" (SparseDrive's weights): det cls 2.0 / box 0.25, map cls 1.0 / points 10.0,
# motion 0.2 / 0.2, planning score 0.5 / waypoints 1.0
PAPER_LOSS_WEIGHTS = {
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
}


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_experiments_hold_the_paper_settings(name, tmp_path):
    system, preset, cameras, n_hist = EXPERIMENTS[name]
    cfg = compose_cfg("train", [f"+experiment={name}"], tmp_path)
    assert cfg.model._target_.endswith(system) and cfg.hydra.runtime.choices["model/net"] == preset
    assert cfg.model.net.num_views == cameras and cfg.data.n_hist == n_hist == cfg.memory.queue_len
    assert list(cfg.data.image_hw) == [352, 640] and cfg.data.batch_size == 64 and cfg.trainer.max_epochs == 100
    assert cfg.backbone.name == "resnet34" and cfg.model.optimizer.lr == pytest.approx(4e-4)
    assert (cfg.diffusion.train_trunc, cfg.diffusion.infer_start, cfg.diffusion.inference_steps) == (50, 8, 2)
    assert (cfg.ars.detection, cfg.ars.map, cfg.ars.motion, cfg.ars.planning) == (0.30, 0.45, 0.30, 0.30)
    assert dict(cfg.model.net.loss_weights) == PAPER_LOSS_WEIGHTS


def test_the_cpu_preset_departs_from_the_paper_loss_weights_only_in_the_planning_score(tmp_path):
    """The synthetic default trains plan/cls at 2.0 (docs/experiments.md, "plan/cls 2.0 at three seeds")."""
    weights = dict(compose_cfg("train", [], tmp_path).model.net.loss_weights)
    assert weights == {**PAPER_LOSS_WEIGHTS, "plan/cls": 2.0}


def test_unknown_experiment_lists_the_choices(tmp_path):
    with pytest.raises(Exception, match=r"(?s)navsim_v1.*nuscenes"):
        compose_cfg("train", ["+experiment=navsim_v3"], tmp_path)


def test_sweep_keys_reach_the_network(tiny_world, make_cfg):
    cfg = make_cfg(
        "train", ["ars.planning=0.2", "diffusion.inference_steps=5", "memory=raw", "model.net.refine_from=sample"]
    )
    net = hydra.utils.instantiate(cfg.model.net)
    assert net.ars.thresholds["plan"] == pytest.approx(0.2) and net.ars.thresholds["agent"] == pytest.approx(0.3)
    assert net.diffusion.timesteps == [16, 12, 8, 4, 0] and net.memory_mode == "raw" and net.refine_from == "sample"
    off = hydra.utils.instantiate(make_cfg("train", ["ars=off"]).model.net)
    assert set(off.ars.thresholds.values()) == {0.0}
