"""K-means anchors from a training split's ground truth (``python -m united.anchors data=<dataset>``).

Writes one ``.npy`` file per task of ``united.model.tasks.TASKS`` (``agent`` (Na, 11), ``map`` (Nm, 20, 2), ``plan``
(Np, 8, 2), ``path`` (Npath, 20, 2), ``traj`` (Ntraj, 6, 2)) and ``anchors_report.json`` (coverage: mean distance
from each GT to its nearest anchor). A count of 0 skips that task (e.g. ``map`` for a source without maps). The CLI
names each file after its count (``plan_16.npy``), so the anchors of several counts sit side by side and
``conf/anchors/*.yaml`` picks the file of ``anchors.counts.<task>``: a count without its file is refused by
``united.model.priors.load_anchor``, never replaced by another.

Choices (the paper is silent); what a task clusters is its ``TaskSpec.anchor_gt``:
* box anchors cluster box centres (x, y, z) within 55 m BEV distance, as SparseDrive; each anchor carries
  the mean log size (w, l, h) of its cluster's members, yaw 0 (sin 0, cos 1, as Sparse4D) and zero velocity;
* map anchors cluster the polylines resampled to 20 points (40-d vectors, driving order as stored);
* trajectories cluster the full (x, y) sequences: plan = 8 poses x 0.5 s, traj = the first 6 poses, path =
  the 20 m path at 1 m; only samples whose targets are fully valid enter;
* fewer distinct GT samples than anchors is an error (sampling with replacement would only duplicate anchors,
  k-means++ would draw NaN centres).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
from hydra.utils import instantiate
from scipy.cluster.vq import kmeans2

from united.data.schema import FrameSource
from united.model.priors import AnchorError, load_anchor  # noqa: F401  (the model of earlier revisions imports them here)
from united.model.tasks import TASKS

log = logging.getLogger(__name__)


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
    """Ground truth of every frame of ``split`` (no images), per task (its ``TaskSpec.anchor_gt``)."""
    gt: dict[str, list] = {task: [] for task in TASKS}
    seen = 0
    for scene in source.scenes(split):
        for i in range(source.num_frames(scene)):
            frame = source.load_frame(scene, i, with_images=False)
            for task, spec in TASKS.items():
                gt[task].append(spec.anchor_gt(frame))
            seen += 1
            if max_frames and seen >= max_frames:
                break
        if max_frames and seen >= max_frames:
            break
    log.info("anchors: %d frames of split '%s' from %s", seen, split, source.name)
    return {task: np.concatenate(rows) if rows else np.zeros((0, 1)) for task, rows in gt.items()}


def agent_anchors(xyz: np.ndarray, log_size: np.ndarray, k: int, seed: int) -> np.ndarray:
    """(k, 11) x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy, vz."""
    centres = kmeans(xyz, k, seed)
    member = np.argmin(np.linalg.norm(xyz[:, None] - centres[None], axis=-1), 1)
    sizes = np.stack([log_size[member == j].mean(0) if (member == j).any() else log_size.mean(0) for j in range(k)])
    out = np.zeros((k, 11))
    out[:, :3], out[:, 3:6], out[:, 7] = centres, sizes, 1.0
    return out


def cluster(task: str, data: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, float]:
    """``k`` anchors of ``task`` from its ground-truth rows, and their coverage."""
    if TASKS[task].box:  # rows: centre x, y, z and log w, l, h
        anchors = agent_anchors(data[:, :3], data[:, 3:], k, seed)
        return anchors, coverage(data[:, :3], anchors[:, :3])
    anchors = kmeans(data.reshape(len(data), -1), k, seed).reshape(k, *data.shape[1:])
    return anchors, coverage(data, anchors, points=data.shape[1])


def build_anchors(
    source: FrameSource,
    split: str,
    counts: dict[str, int],
    out_dir: str | Path,
    seed: int = 0,
    max_frames: int | None = None,
    file_name: str = "{kind}.npy",
) -> dict[str, np.ndarray]:
    """Cluster the GT of ``split`` into ``counts[task]`` anchors per task, write the .npy files (named by
    ``file_name``, with ``{kind}`` the task and ``{count}``) and add them to the report (keyed by file name)."""
    unknown = set(counts) - set(TASKS)
    if unknown:
        raise ValueError(f"anchors: option counts has unknown tasks {sorted(unknown)} (known: {tuple(TASKS)})")
    gt = collect(source, split, max_frames)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    anchors, report = {}, {}
    for kind, k in counts.items():
        if not k:
            continue
        data = gt[kind]
        distinct = len(np.unique(data.reshape(len(data), -1), axis=0))  # k-means++ draws NaN centres past it
        if distinct < k:
            raise ValueError(
                f"anchors: counts.{kind} = {k} but split '{split}' of {source.name} has only "
                f"{len(data)} ground-truth samples for '{kind}' ({distinct} distinct); lower "
                f"counts.{kind}"
            )
        anchors[kind], cov = cluster(kind, data, k, seed)
        name = file_name.format(kind=kind, count=k)
        np.save(out_dir / name, anchors[kind].astype(np.float32))
        report[name.removesuffix(".npy")] = {"count": k, "num_gt": len(data), "coverage_m": cov}
        print(f"{kind}: {k} anchors from {len(data)} GT, coverage {cov:.3f} m -> {out_dir / name}")
    report_path = out_dir / "anchors_report.json"
    try:
        earlier = json.loads(report_path.read_text()) if report_path.is_file() else {}  # the other cached counts
    except json.JSONDecodeError:
        log.warning("anchors: %s is not valid JSON; rewritten with this run's entries only", report_path)
        earlier = {}
    report_path.write_text(json.dumps({**earlier, **report}, indent=2, sort_keys=True))
    return anchors


@hydra.main(version_base="1.3", config_path="../../conf", config_name="anchors")
def main(cfg) -> None:
    if cfg.data.get("prepare"):  # e.g. generate the synthetic world on first use
        instantiate(cfg.data.prepare)()
    source = instantiate(cfg.data.source)
    if not hasattr(source, "load_frame"):  # a `_partial_: true` factory, as the DataModule receives it
        source = source()
    build_anchors(
        source,
        cfg.get("split", "train"),
        dict(cfg.counts),
        cfg.out_dir,
        seed=cfg.get("seed", 0),
        max_frames=cfg.get("max_frames"),
        file_name=cfg.get("file_name", "{kind}.npy"),
    )


if __name__ == "__main__":
    main()
