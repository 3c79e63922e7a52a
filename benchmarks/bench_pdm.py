"""Scoring throughput of the PDM scorer (v1 PDMS, v2 EPDMS) on navtest-sized hand-built scenes, optionally side by
side with an earlier commit's scorer in the same run.

Run: .venv/bin/python benchmarks/bench_pdm.py [--scenes 24] [--workers 0] [--baseline <git rev>]
``--workers 0`` uses one process per core. ``--baseline`` extracts that commit's src/ (git archive) into a
temporary folder and times it in a subprocess right before this tree, on the same scenes.
Scenes: a 3-lane road cut into 10 m lane pieces (60 lanes), an intersection, a red light on every
other scene, 30 objects (cars, trucks, pedestrians in the side lanes, faster traffic ahead in the ego lane,
cones); the scored agent is constant velocity."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from united.agents import ConstantVelocityAgent
from united.metrics.pdm import PDMScenario, mean_scores, score_many
from united.metrics.pdm.scenes import AgentSpec, RoadSpec, straight_clip

NAVTEST_SCENES = 12146
ROOT = Path(__file__).resolve().parents[1]


def make_items(n: int, seed: int = 0) -> list[tuple]:
    rng = np.random.default_rng(seed)
    items = []
    for k in range(n):
        agents = [
            AgentSpec(
                i,
                float(rng.uniform(-30, 140)),
                float(rng.choice([3.5, 7.0])),
                vx=float(rng.uniform(0, 14)),
                label=str(rng.choice(["car", "car", "truck", "pedestrian"])),
            )
            for i in range(22)
        ]  # neighbouring lanes
        agents += [
            AgentSpec(50 + i, float(rng.uniform(50, 140)), 0.0, vx=float(rng.uniform(10, 14))) for i in range(5)
        ]  # the ego lane: traffic ahead driving away
        agents += [
            AgentSpec(100 + i, float(rng.uniform(10, 120)), 8.9, label="traffic_cone", length=0.5, width=0.5)
            for i in range(3)
        ]
        road = RoadSpec(
            lanes=(0, 1, 2), segment=10.0, intersection=(70.0, 90.0), red_light=(70.0, 90.0) if k % 2 else None
        )
        clip = straight_clip(ego_speed=float(rng.uniform(3, 14)), agents=agents, road=road, token=f"bench{k}")
        items.append((PDMScenario.from_clip(clip), ConstantVelocityAgent().plan(clip.current).trajectory))
    return items


def rate(items: list[tuple], version: str, workers: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    results = score_many(items, version, workers=workers)
    return len(items) / (time.perf_counter() - t0), mean_scores(results)["score"]


def measure(scenes: int, workers: int) -> dict:
    items = make_items(scenes)
    out = {}
    for version in ("v1", "v2"):
        one, score = rate(items, version, 1)
        many, _ = rate(items, version, workers)
        out[version] = {"one": one, "many": many, "score": score}
    return out


def baseline(rev: str, scenes: int, workers: int) -> dict:
    """``measure`` with the scorer of commit ``rev`` (its src/ on PYTHONPATH, this script unchanged)."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        env = dict(os.environ, PYTHONPATH=str(Path(tmp) / "src"))
        run = subprocess.run(
            [sys.executable, __file__, "--scenes", str(scenes), "--workers", str(workers), "--json"],
            env=env,
            check=True,
            capture_output=True,
            text=True,
            cwd=tmp,
        )
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=24)
    parser.add_argument("--workers", type=int, default=0, help="processes; 0 = one per core")
    parser.add_argument("--baseline", default=None, help="git revision to time side by side")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    workers = args.workers or os.cpu_count() or 1
    if args.json:
        print(json.dumps(measure(args.scenes, workers)))
        return
    rows = {f"baseline {args.baseline}": baseline(args.baseline, args.scenes, workers)} if args.baseline else {}
    rows["this tree"] = measure(args.scenes, workers)
    print(f"scenes: {args.scenes}, workers: {workers} of {os.cpu_count()} cores")
    for name, result in rows.items():
        for version, r in result.items():
            print(
                f"{name:>20} {version}: 1 core {r['one']:.2f} scenes/s | {workers} workers {r['many']:.2f} scenes/s "
                f"(x{r['many'] / r['one']:.2f}) | navtest {NAVTEST_SCENES} scenes: "
                f"{NAVTEST_SCENES / r['one'] / 60:.1f} min on 1 core, {NAVTEST_SCENES / r['many'] / 60:.1f} min "
                f"with {workers} workers | mean score {r['score']:.3f}"
            )
    if args.baseline:
        base, new = rows[f"baseline {args.baseline}"], rows["this tree"]
        print("speed-up (1 core): " + ", ".join(f"{v} x{new[v]['one'] / base[v]['one']:.2f}" for v in new))


if __name__ == "__main__":
    main()
