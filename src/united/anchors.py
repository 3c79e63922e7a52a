"""K-means anchors from a training split's ground truth (``python -m united.anchors data=<dataset>``).

Writes ``agent.npy`` (Na, 11), ``map.npy`` (Nm, 20, 2), ``plan.npy`` (Np, 8, 2), ``path.npy`` (Npath, 20, 2),
``traj6.npy`` (Ntraj, 6, 2) and ``anchors_report.json`` (coverage: mean distance from each GT to its nearest
anchor). A count of 0 skips that kind (e.g. ``map`` for a source without maps).

Choices (the paper is silent):
* agent anchors cluster box centres (x, y, z) within 55 m BEV distance, as SparseDrive; each anchor carries
  the mean log size (w, l, h) of its cluster's members, yaw 0 (sin 0, cos 1, as Sparse4D) and zero velocity;
* map anchors cluster the polylines resampled to 20 points (40-d vectors, driving order as stored);
* trajectories cluster the full (x, y) sequences: plan = 8 poses x 0.5 s, traj6 = the first 6 poses, path =
  the 20 m path at 1 m; only samples whose targets are fully valid enter;
* fewer GT samples than anchors is an error (sampling with replacement would only duplicate anchors).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
from hydra.utils import instantiate
from scipy.cluster.vq import kmeans2

from united.data.geometry import resample_polyline
from united.data.schema import Frame, FrameSource

log = logging.getLogger(__name__)
AGENT_RANGE_M = 55.0
MAP_POINTS = 20
KINDS = ("agent", "map", "plan", "path", "traj6")


def kmeans(data: np.ndarray, k: int, seed: int = 0, iters: int = 50) -> np.ndarray:
    """(k, D) centres of (N, D) ``data`` (k-means++ init, Lloyd iterations, deterministic for a seed)."""
    centres, _ = kmeans2(np.asarray(data, np.float64), k, iter=iters, minit="++", seed=np.random.default_rng(seed))
    return centres


def coverage(gt: np.ndarray, anchors: np.ndarray, points: int = 1) -> float:
    """Mean over GT of the distance to the nearest anchor; with ``points`` > 1 the vectors are (points x D)
    sequences and the distance is the mean point-wise L2 (average displacement)."""
    g = gt.reshape(len(gt), points, -1)
    a = anchors.reshape(len(anchors), points, -1)
    d = np.linalg.norm(g[:, None] - a[None], axis=-1).mean(-1)  # (N, K)
    return float(d.min(1).mean())


def collect(source: FrameSource, split: str, max_frames: int | None = None) -> dict[str, np.ndarray]:
    """Ground truth of every frame of ``split`` (no images), per anchor kind."""
    gt: dict[str, list] = {k: [] for k in (*KINDS, "agent_size")}
    seen = 0
    for scene in source.scenes(split):
        for i in range(source.num_frames(scene)):
            _add(gt, source.load_frame(scene, i, with_images=False))
            seen += 1
            if max_frames and seen >= max_frames:
                break
        if max_frames and seen >= max_frames:
            break
    log.info("anchors: %d frames of split '%s' from %s", seen, split, source.name)
    shapes = {"agent": (3,), "agent_size": (3,), "map": (MAP_POINTS, 2), "plan": (8, 2), "path": (20, 2),
              "traj6": (6, 2)}
    return {k: np.asarray(v, np.float64).reshape(-1, *shapes[k]) for k, v in gt.items()}


def _add(gt: dict[str, list], f: Frame) -> None:
    b = f.agents.boxes
    near = np.hypot(b[:, 0], b[:, 1]) < AGENT_RANGE_M
    gt["agent"] += list(b[near, :3])
    gt["agent_size"] += list(np.log(np.maximum(b[near][:, [4, 3, 5]], 1e-3)))  # log w, l, h
    gt["map"] += [resample_polyline(line, MAP_POINTS) for line in f.map.lines if len(line) > 1]
    fut = f.ego_future
    if fut.valid.all():
        gt["plan"].append(fut.poses[:, :2])
    if fut.valid[:6].all():
        gt["traj6"].append(fut.poses[:6, :2])
    if fut.path_valid.all():
        gt["path"].append(fut.path)


def agent_anchors(xyz: np.ndarray, log_size: np.ndarray, k: int, seed: int) -> np.ndarray:
    """(k, 11) x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy, vz."""
    centres = kmeans(xyz, k, seed)
    member = np.argmin(np.linalg.norm(xyz[:, None] - centres[None], axis=-1), 1)
    sizes = np.stack([log_size[member == j].mean(0) if (member == j).any() else log_size.mean(0) for j in range(k)])
    out = np.zeros((k, 11))
    out[:, :3], out[:, 3:6], out[:, 7] = centres, sizes, 1.0
    return out


def build_anchors(source: FrameSource, split: str, counts: dict[str, int], out_dir: str | Path, seed: int = 0,
                  max_frames: int | None = None) -> dict[str, np.ndarray]:
    """Cluster the GT of ``split`` into ``counts[kind]`` anchors per kind, write the .npy files and the report."""
    unknown = set(counts) - set(KINDS)
    if unknown:
        raise ValueError(f"anchors: option counts has unknown kinds {sorted(unknown)} (known: {KINDS})")
    gt = collect(source, split, max_frames)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    anchors, report = {}, {}
    for kind, k in counts.items():
        if not k:
            continue
        data = gt[kind]
        if len(data) < k:
            raise ValueError(f"anchors: counts.{kind} = {k} but split '{split}' of {source.name} has only "
                             f"{len(data)} ground-truth samples for '{kind}'; lower counts.{kind}")
        if kind == "agent":
            anchors[kind] = agent_anchors(data, gt["agent_size"], k, seed)
            cov = coverage(data, anchors[kind][:, :3])
        else:
            anchors[kind] = kmeans(data.reshape(len(data), -1), k, seed).reshape(k, *data.shape[1:])
            cov = coverage(data, anchors[kind], points=data.shape[1])
        np.save(out_dir / f"{kind}.npy", anchors[kind].astype(np.float32))
        report[kind] = {"count": k, "num_gt": len(data), "coverage_m": cov}
        print(f"{kind}: {k} anchors from {len(data)} GT, coverage {cov:.3f} m")
    (out_dir / "anchors_report.json").write_text(json.dumps(report, indent=2))
    return anchors


@hydra.main(version_base="1.3", config_path="../../conf", config_name="anchors")
def main(cfg) -> None:
    if cfg.data.get("prepare"):  # e.g. generate the synthetic world on first use
        instantiate(cfg.data.prepare)()
    source = instantiate(cfg.data.source)
    if not hasattr(source, "load_frame"):  # a `_partial_: true` factory, as the DataModule receives it
        source = source()
    build_anchors(source, cfg.get("split", "train"), dict(cfg.counts), cfg.out_dir,
                  seed=cfg.get("seed", 0), max_frames=cfg.get("max_frames"))


if __name__ == "__main__":
    main()
