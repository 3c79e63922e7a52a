"""K-means anchors from a training split's ground truth (``python -m united.anchors data=<dataset>``), and the
checking loader the model reads them with.

Writes ``agent`` (Na, 11), ``map`` (Nm, 20, 2), ``plan`` (Np, 8, 2), ``path`` (Npath, 20, 2) and ``traj6``
(Ntraj, 6, 2) ``.npy`` files and ``anchors_report.json`` (coverage: mean distance from each GT to its nearest
anchor). A count of 0 skips that kind (e.g. ``map`` for a source without maps). The CLI names each file after its
count (``plan_16.npy``), so the anchors of several counts sit side by side and ``conf/anchors/*.yaml`` picks the
file of ``anchors.counts.<kind>``: a count without its file is refused by ``load_anchor``, never replaced by another.

Choices (the paper is silent):
* agent anchors cluster box centres (x, y, z) within 55 m BEV distance, as SparseDrive; each anchor carries
  the mean log size (w, l, h) of its cluster's members, yaw 0 (sin 0, cos 1, as Sparse4D) and zero velocity;
* map anchors cluster the polylines resampled to 20 points (40-d vectors, driving order as stored);
* trajectories cluster the full (x, y) sequences: plan = 8 poses x 0.5 s, traj6 = the first 6 poses, path =
  the 20 m path at 1 m; only samples whose targets are fully valid enter;
* fewer distinct GT samples than anchors is an error (sampling with replacement would only duplicate anchors,
  k-means++ would draw NaN centres).
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.utils import instantiate
from scipy.cluster.vq import kmeans2

from united.data.geometry import resample_polyline
from united.data.schema import Frame, FrameSource

log = logging.getLogger(__name__)
AGENT_RANGE_M = 55.0
MAP_POINTS = 20
KINDS = ("agent", "map", "plan", "path", "traj6")
COUNTED_NAME = re.compile(r"(?P<kind>.+)_(?P<count>\d+)\.npy")  # plan_16.npy: 16 plan anchors


class AnchorError(ValueError):
    """An anchor prior that cannot be used; the message names the task, the file and what is wrong."""


def load_anchor(task: str, source) -> torch.Tensor:
    """A task's anchor prior (N, ...) from an array or a `.npy` path, checked before any model is built: numeric,
    at least one anchor, finite, and as many anchors as a counted file name (``plan_16.npy``) says."""
    where, expected = f"anchors of task {task!r}", None
    if isinstance(source, (str, Path)):
        path = Path(source)
        counted = COUNTED_NAME.fullmatch(path.name)
        if not path.is_file():
            raise FileNotFoundError(_missing_anchor(task, path, counted))
        where, expected = f"anchor file {path} (task {task!r})", counted and int(counted["count"])
        try:
            source = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise AnchorError(f"{where}: not a readable .npy array ({err})") from err
        if not isinstance(source, np.ndarray):
            raise AnchorError(f"{where}: an .npz archive, not a single .npy array")
    a = np.asarray(source)
    if a.dtype.kind not in "fiu":
        raise AnchorError(f"{where}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim < 2 or len(a) == 0:
        raise AnchorError(f"{where}: shape {a.shape} holds no anchors (expected (N, ...) with N >= 1)")
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(1)
    if bad.any():
        raise AnchorError(
            f"{where}: {int(bad.sum())} of {len(a)} anchors hold NaN or inf (first: anchor "
            f"{int(bad.argmax())}); rebuild them with `python -m united.anchors`"
        )
    if expected is not None and len(a) != expected:
        raise AnchorError(
            f"{where}: holds {len(a)} anchors, its name says {expected}; rebuild it with "
            f"`python -m united.anchors anchors.counts.{counted['kind']}={expected}`"
        )
    return torch.as_tensor(a, dtype=torch.float32)


def _missing_anchor(task: str, path: Path, counted: re.Match | None) -> str:
    """The refusal for an absent anchor file; for a counted name it names the count option and the cached counts."""
    if not counted:
        return (
            f"anchor file for task {task!r} not found: {path}; build it with "
            f"`python -m united.anchors anchors={path.parent.name}`"
        )
    kind, count = counted["kind"], counted["count"]
    cached = sorted(p.name for p in path.parent.glob(f"{kind}_*.npy") if COUNTED_NAME.fullmatch(p.name))
    have = f"{path.parent} has {', '.join(cached)}" if cached else f"{path.parent} has no {kind} anchors"
    return (
        f"anchors.counts.{kind}={count}: no anchor file {path} for task {task!r} ({have}); build it with "
        f"`python -m united.anchors anchors={path.parent.name} anchors.counts.{kind}={count}` (k-means over the "
        f"training split, cached beside the others) or choose a count that is there"
    )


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
    shapes = {
        "agent": (3,),
        "agent_size": (3,),
        "map": (MAP_POINTS, 2),
        "plan": (8, 2),
        "path": (20, 2),
        "traj6": (6, 2),
    }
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


def build_anchors(
    source: FrameSource,
    split: str,
    counts: dict[str, int],
    out_dir: str | Path,
    seed: int = 0,
    max_frames: int | None = None,
    file_name: str = "{kind}.npy",
) -> dict[str, np.ndarray]:
    """Cluster the GT of ``split`` into ``counts[kind]`` anchors per kind, write the .npy files (named by
    ``file_name``, with ``{kind}`` and ``{count}``) and add them to the report (keyed by file name)."""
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
        distinct = len(np.unique(data.reshape(len(data), -1), axis=0))  # k-means++ draws NaN centres past it
        if distinct < k:
            raise ValueError(
                f"anchors: counts.{kind} = {k} but split '{split}' of {source.name} has only "
                f"{len(data)} ground-truth samples for '{kind}' ({distinct} distinct); lower "
                f"counts.{kind}"
            )
        if kind == "agent":
            anchors[kind] = agent_anchors(data, gt["agent_size"], k, seed)
            cov = coverage(data, anchors[kind][:, :3])
        else:
            anchors[kind] = kmeans(data.reshape(len(data), -1), k, seed).reshape(k, *data.shape[1:])
            cov = coverage(data, anchors[kind], points=data.shape[1])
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
