"""One PDM evaluation path: baselines and a checkpoint's planner agent scored by ``evaluate_planner``, the
systems' validation scoring through the same ``PlanScorer``, the agent reset where each scene starts."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from united.agents import build_agent
from united.agents.model import ModelPlanner
from united.data.clips import ClipDataset
from united.data.synthetic import SyntheticSource
from united.metrics.pdm import PDMResult
from united.metrics.pdm.evaluate import evaluate_planner
from united.runtime import build_datamodule, build_system, build_trainer
from united.systems.base import seed_from
from united.utils.records import to_float_dict

# The numbers of the loop this function replaced (united.evaluation at commit 3788550) on the tiny world's
# val / test scene: PDMS (v1) and EPDMS (v2) with the sub-scores that separate the three planners.
OLD = {
    ("v1", "val", "expert"): {"pdms": 0.999404, "ep": 0.998570},
    ("v1", "val", "stationary"): {"pdms": 0.970666, "ep": 0.929598},
    ("v1", "test", "constant_velocity"): {"pdms": 0.0, "nc": 0.2, "dac": 0.2},
    ("v1", "test", "stationary"): {"pdms": 0.693827, "ep": 0.425184, "comfort": 0.6},
    ("v2", "val", "stationary"): {"epdms": 0.925384, "ec": 0.5},  # EC: each plan against the previous frame's
    ("v2", "test", "stationary"): {"epdms": 0.507818, "lk": 0.4, "hc": 0.0},
}


class Recorder:
    """Wraps a planner agent: what it was asked (reset points, images given) and what it planned."""

    def __init__(self, agent) -> None:
        self.agent, self.name, self.needs_images = agent, agent.name, agent.needs_images
        self.resets, self.seen, self.plans = [], [], {}

    def reset(self) -> None:
        self.resets.append(len(self.seen))
        self.agent.reset()

    def plan(self, frame):
        self.seen.append(frame)
        plan = self.agent.plan(frame)
        self.plans[frame.token] = plan.trajectory
        return plan


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def splits(tiny_world) -> dict[str, ClipDataset]:
    source = SyntheticSource(tiny_world["root"])
    return {s: ClipDataset(source, s, n_hist=1, n_future=8, with_images=False) for s in ("train", "val", "test")}


def test_baselines_score_what_the_former_loop_did(make_cfg):
    cfg = make_cfg("eval")
    datasets = {"val": build_datamodule(cfg, "validate").val_set, "test": build_datamodule(cfg, "test").test_set}
    for (version, split, name), expected in OLD.items():
        got = evaluate_planner(build_agent(name), datasets[split], version=version)
        assert got == pytest.approx({**got, **expected}, abs=1e-6), (version, split, name)


def test_agent_is_reset_at_every_scene_start_and_given_images_only_when_it_needs_them(splits, monkeypatch):
    dataset = splits["train"]  # two scenes
    unscored = lambda items, version, workers: [dict.fromkeys(PDMResult.metric_names(version), 1.0)] * len(items)
    monkeypatch.setattr("united.metrics.pdm.evaluate.score_many", unscored)  # what is streamed is under test
    starts = [i for i in range(len(dataset)) if dataset.scene_start(i)]
    assert len(starts) == 2
    for needs_images in (False, True):
        agent = Recorder(build_agent("stationary"))
        agent.needs_images = needs_images
        evaluate_planner(agent, dataset)
        assert agent.resets == starts and len(agent.seen) == len(dataset)
        assert all((f.cameras.images is not None) == needs_images for f in agent.seen)
        assert [f.token for f in agent.seen] == [dataset.get_clip(i).current.token for i in range(len(dataset))]


def test_bad_version_is_refused(splits):
    with pytest.raises(ValueError, match="version 'v3'"):
        evaluate_planner(build_agent("expert"), splits["val"], version="v3")


def test_model_agent_scores_and_plans_as_the_systems_validation_loop(make_cfg):
    """A tiny untrained checkpoint: the Lightning validation loop (batch 1, its own scoring of the batch plans) and
    the checkpoint's streaming planner agent under evaluate_planner plan the same trajectories, bit for bit, and
    score the same PDMS."""
    tiny_net = ["backbone.name=resnet10t", "model.net.dim=32", "model.net.num_blocks=1"]
    cfg = make_cfg("eval", ["data.batch_size=1", "trainer.limit_val_batches=1.0", *tiny_net])
    torch.manual_seed(0)
    system = build_system(cfg)
    with torch.no_grad():  # the zero-initialised heads of a new model would plan the anchors whatever it saw
        for param in system.net.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=torch.Generator().manual_seed(param.numel())))
    datamodule = build_datamodule(cfg, stage="validate")
    L.seed_everything(0)
    build_trainer(cfg, with_callbacks=False).validate(system, datamodule=datamodule)
    loop = {k.removeprefix("val/"): v for k, v in to_float_dict(system.trainer.callback_metrics).items()}
    loop_plans = {token: np.asarray(plan) for token, plan in system.submission.items()}

    seed_from(system.seed, "val", 0)  # the noise the validation loop drew, from the global generator
    agent = Recorder(ModelPlanner(system, cfg, seed=None))
    scores = evaluate_planner(agent, datamodule.val_set, version=cfg.model.pdm_version)
    assert agent.plans.keys() == loop_plans.keys() and len(loop_plans) == len(datamodule.val_set)
    for token, plan in loop_plans.items():
        np.testing.assert_array_equal(agent.plans[token], plan, err_msg=token)
    assert scores == pytest.approx({k: loop[k] for k in scores}, abs=1e-6)
