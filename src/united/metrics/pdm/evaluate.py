"""PDM evaluation of a planner agent over a dataset split: the one path behind ``united.eval agent=...``, the
baselines printed beside a training run and benchmarks/bench_planner.py; the systems score their own batch
predictions during validation / test with the same ``PlanScorer``, so every number is comparable by construction.

A planner agent (navsim / CARLA sense, ``united.agents``) answers ``plan(frame) -> Plan`` and is ``reset()`` where
a scene starts, so a checkpoint carries its streaming memory through a scene exactly as in the systems' loop."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from united.data.schema import Clip
from united.metrics.pdm.metric import PDMSMetric
from united.metrics.pdm.scenario import PDMScenario
from united.metrics.pdm.scorer import PDMResult, score_many

SCORE_CHUNK = 256  # samples per score_many call: bounded memory, and a process pool per chunk amortised


class PlanScorer:
    """PDM results of the plans of one evaluation pass, given in stream order. Each sample's item carries the
    previous frame's (scenario, trajectory) of the same scene, which the v2 extended comfort (EC) compares against."""

    def __init__(self, version: str = "v1", workers: int = 1) -> None:
        self.version, self.workers = version, workers
        self.previous: dict[str, tuple[int, PDMScenario, np.ndarray]] = {}

    def item(self, clip: Clip, trajectory: np.ndarray) -> tuple:
        scenario = PDMScenario.from_clip(clip)
        scene, index = clip.current.scene, clip.current.index
        prev = self.previous.get(scene)
        self.previous[scene] = (index, scenario, trajectory)
        if prev is not None and prev[0] == index - 1:
            return scenario, trajectory, (prev[1], prev[2])
        return scenario, trajectory

    def score(self, clips: Sequence[Clip], trajectories: Sequence[np.ndarray]) -> list[PDMResult]:
        """One result per (clip, (8, 3) trajectory in the clip's current rear-axle frame)."""
        if len(clips) != len(trajectories):
            raise ValueError(f"PlanScorer.score: {len(clips)} clips but {len(trajectories)} trajectories")
        items = [self.item(clip, np.asarray(traj, np.float64)) for clip, traj in zip(clips, trajectories)]
        return score_many(items, self.version, workers=self.workers)


def evaluate_planner(agent, dataset, version: str = "v1", workers: int = 1) -> dict[str, float]:
    """Mean PDM sub-scores (``pdms`` or ``epdms``, ``nc``, ``dac``, ...) of ``agent`` streamed over ``dataset``.

    ``dataset`` is a ``ClipDataset`` (samples of a scene contiguous and in time order, ``scene_start(i)`` where
    one begins); ``version`` is NAVSIM's "v1" (PDMS) or "v2" (EPDMS); ``workers`` scoring processes (0: every
    core). The agent sees the current frame, with its camera images when ``agent.needs_images``."""
    if len(dataset) == 0:
        raise ValueError("evaluate_planner: the dataset holds no samples")
    metric, scorer = PDMSMetric(version, sync_on_compute=False), PlanScorer(version, workers)
    clips, plans = [], []
    for i in range(len(dataset)):
        if dataset.scene_start(i):
            agent.reset()
        clip = dataset.get_clip(i)
        frame = dataset.get_clip(i, with_images=True).current if agent.needs_images else clip.current
        clips.append(clip)
        plans.append(agent.plan(frame).trajectory)
        if len(clips) == SCORE_CHUNK or i == len(dataset) - 1:
            metric.update([c.current.token for c in clips], scorer.score(clips, plans))
            clips, plans = [], []
    return {k: float(v) for k, v in metric.compute().items()}
