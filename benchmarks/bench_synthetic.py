"""Frames per second of synthetic data generation (simulation + rendering + writing), one process.

Reports wall-clock frames/s and frames per CPU-second of this process (robust when other jobs share the machine).
Run: .venv/bin/python benchmarks/bench_synthetic.py [--scenes 4]
With ``--pdms N``: instead, the NAVSIM v1 PDM score of the expert / constant-velocity / stationary planners on every
clip of a fresh N-scene dataset (all splits), the sanity check that the logged expert is a good planner."""

import argparse
import tempfile
import time

from united.data.synthetic.storage import DatasetSettings, generate_dataset


def measure(scenes: int, image_size: tuple[int, int], rig: str) -> tuple[float, float]:
    settings = DatasetSettings(scenes=scenes, seed=0, rig=rig, frames=20, image_size=image_size)
    with tempfile.TemporaryDirectory() as root:
        wall, cpu = time.perf_counter(), time.process_time()
        generate_dataset(root, settings, workers=1)
        frames = scenes * settings.frames
        return frames / (time.perf_counter() - wall), frames / (time.process_time() - cpu)


def pdms_table(scenes: int, seed: int = 0) -> None:
    from united.agents import build_agent
    from united.data.clips import ClipDataset
    from united.data.synthetic import SyntheticSource
    from united.metrics.pdm import PDMScenario, PDMScorer, mean_scores

    settings = DatasetSettings(scenes=scenes, seed=seed, frames=20, image_size=(16, 32))
    with tempfile.TemporaryDirectory() as root:
        generate_dataset(root, settings)
        source = SyntheticSource(root)
        clips = [
            ds.get_clip(i)
            for split in ("train", "val", "test")
            for ds in [ClipDataset(source, split, n_hist=3, n_future=8, with_images=False)]
            for i in range(len(ds))
        ]
    scenarios, scorer = [PDMScenario.from_clip(c) for c in clips], PDMScorer("v1")
    print(f"{len(clips)} clips from {scenes} scenes (seed {seed})")
    print("| planner | PDMS | NC | DAC | TTC | EP | C |\n|---|---|---|---|---|---|---|")
    for name in ("expert", "constant_velocity", "stationary"):
        agent = build_agent(name)
        m = mean_scores([scorer.score(s, agent.plan(c.current).trajectory) for s, c in zip(scenarios, clips)])
        print(
            f"| {name} | {m['score']:.3f} | {m['nc']:.3f} | {m['dac']:.3f} | {m['ttc']:.3f} | {m['ep']:.3f} | "
            f"{m['comfort']:.3f} |"
        )


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--pdms", type=int, default=0, metavar="N", help="PDM table on N scenes instead of speed")
    args = p.parse_args()
    if args.pdms:
        pdms_table(args.pdms)
        raise SystemExit
    base_wall, base_cpu = measure(args.scenes, (96, 192), "nuscenes6")
    print(f"nuscenes6 96x192 : {base_wall:.2f} frames/s wall, {base_cpu:.2f} frames/CPU-s")
    for rig, size in (("navsim8", (96, 192)), ("nuscenes6", (352, 640))):
        wall, cpu = measure(args.scenes, size, rig)
        print(
            f"{rig} {size[0]}x{size[1]} : {wall:.2f} frames/s wall, {cpu:.2f} frames/CPU-s "
            f"(CPU ratio to default {cpu / base_cpu:.2f})"
        )
