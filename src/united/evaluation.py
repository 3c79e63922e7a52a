"""PDM scoring of planners over a split: the trained model (from the systems) and the baseline planners
(``united.agents``) go through the same function, so their numbers are comparable by construction."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from united.agents import build_agent
from united.data.schema import Clip
from united.metrics.pdm import PDMScenario, score_many
from united.metrics.pdm.metric import PDMSMetric

log = logging.getLogger(__name__)


def split_dataset(datamodule, split: str):
    return getattr(datamodule, f"{split}_set")


class PDMStream:
    """Builds the PDM items of consecutive samples: the previous frame's (scenario, trajectory) of the same
    scene is attached, which the v2 extended-comfort (EC) term compares against."""

    def __init__(self) -> None:
        self.previous: dict[str, tuple[int, PDMScenario, np.ndarray]] = {}

    def item(self, clip: Clip, trajectory: np.ndarray) -> tuple:
        scenario = PDMScenario.from_clip(clip)
        scene, index = clip.current.scene, clip.current.index
        prev = self.previous.get(scene)
        self.previous[scene] = (index, scenario, trajectory)
        if prev is not None and prev[0] == index - 1:
            return scenario, trajectory, (prev[1], prev[2])
        return scenario, trajectory


def evaluate_planner(name: str, datamodule, split: str, cfg: DictConfig) -> dict[str, float]:
    """Mean PDM sub-scores of baseline planner ``name`` on ``split`` (NAVSIM's version from the model config)."""
    version = cfg.model.get("pdm_version", "v1")
    dataset, agent, stream = split_dataset(datamodule, split), build_agent(name), PDMStream()
    clips = [dataset.get_clip(i) for i in range(len(dataset))]
    items = [stream.item(clip, agent.plan(clip)) for clip in clips]
    metric = PDMSMetric(version, sync_on_compute=False)
    metric.update(
        [clip.token for clip in clips], score_many(items, version=version, workers=cfg.model.get("score_workers") or 1)
    )
    return {k: float(v) for k, v in metric.compute().items()}


def write_submission(system, cfg: DictConfig) -> Path:
    """NAVSIM leaderboard file (token -> navsim Trajectory) of the model's plans on ``cfg.split``, in the layout of
    the config's NAVSIM version."""
    from united.data.navsim import write_navsim_submission

    path = Path(cfg.paths.output_dir) / "submission.pkl"
    write_navsim_submission(path, system.submission, version=cfg.model.get("pdm_version", "v1"))
    return path
