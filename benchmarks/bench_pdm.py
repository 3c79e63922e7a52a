"""Scoring throughput of the PDM scorer (v1 PDMS, v2 EPDMS) on realistic hand-built scenes.

Run: .venv/bin/python benchmarks/bench_pdm.py [--scenes 24] [--workers 2]
Scenes: a 3-lane road cut into 10 m lane pieces (60 lanes), an intersection, a red light on every
other scene, 30 objects (cars, trucks, pedestrians in the side lanes, faster traffic ahead in the ego lane,
cones); the scored agent is constant velocity."""

from __future__ import annotations

import argparse
import time

import numpy as np

from united.agents import ConstantVelocityAgent
from united.metrics.pdm import PDMScenario, mean_scores, score_many
from united.metrics.pdm.scenes import AgentSpec, RoadSpec, straight_clip

NAVTEST_SCENES = 12146


def make_items(n: int, seed: int = 0) -> list[tuple]:
    rng = np.random.default_rng(seed)
    items = []
    for k in range(n):
        agents = [AgentSpec(i, float(rng.uniform(-30, 140)), float(rng.choice([3.5, 7.0])),
                            vx=float(rng.uniform(0, 14)), label=str(rng.choice(["car", "car", "truck", "pedestrian"])))
                  for i in range(22)]  # neighbouring lanes
        agents += [AgentSpec(50 + i, float(rng.uniform(50, 140)), 0.0, vx=float(rng.uniform(10, 14)))
                   for i in range(5)]  # the ego lane: traffic ahead driving away
        agents += [AgentSpec(100 + i, float(rng.uniform(10, 120)), 8.9, label="traffic_cone", length=0.5, width=0.5)
                   for i in range(3)]
        road = RoadSpec(lanes=(0, 1, 2), segment=10.0, intersection=(70.0, 90.0),
                        red_light=(70.0, 90.0) if k % 2 else None)
        clip = straight_clip(ego_speed=float(rng.uniform(3, 14)), agents=agents, road=road, token=f"bench{k}")
        items.append((PDMScenario.from_clip(clip), ConstantVelocityAgent().plan(clip)))
    return items


def rate(items: list[tuple], version: str, workers: int) -> tuple[float, dict]:
    t0 = time.perf_counter()
    results = score_many(items, version, workers=workers)
    return len(items) / (time.perf_counter() - t0), mean_scores(results)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=24)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    t0 = time.perf_counter()
    items = make_items(args.scenes)
    build = (time.perf_counter() - t0) / args.scenes
    print(f"scenes: {args.scenes}, PDMScenario.from_clip: {1e3 * build:.1f} ms/scene")
    for version in ("v1", "v2"):
        one, means = rate(items, version, 1)
        many, _ = rate(items, version, args.workers)
        print(f"{version}: 1 core {one:.2f} scenes/s | {args.workers} workers {many:.2f} scenes/s "
              f"(x{many / one:.2f}) | navtest {NAVTEST_SCENES} scenes: {NAVTEST_SCENES / one / 60:.1f} min on 1 core, "
              f"{NAVTEST_SCENES / many / 60:.1f} min with {args.workers} workers, "
              f"{NAVTEST_SCENES / (one * 16) / 60:.1f} min at 16 cores (linear) | mean score {means['score']:.3f}")


if __name__ == "__main__":
    main()
