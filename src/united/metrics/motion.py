"""End-to-end motion metrics on matched detections (UniAD / SparseDrive protocol).

Per class group (``car`` = the five vehicle classes, ``pedestrian``), detections are matched to GT greedily by
descending score at a 2 m centre distance, per sample. On a matched pair, with K predicted modes (absolute
positions in the ego frame) and the valid GT steps: the best mode is the one with the smallest final displacement;
minADE / minFDE are its mean / final errors; a miss is when min over modes of the max displacement exceeds 2 m;
EPA = (#matches with minFDE < 2 m - 0.5 * #unmatched detections) / #GT. The vehicle grouping is our reading of UniAD.
"""

from __future__ import annotations

import numpy as np

from united.data.schema import AGENT_CLASSES

MOTION_GROUPS: dict[str, tuple[str, ...]] = {
    "car": ("car", "truck", "bus", "trailer", "construction_vehicle"),
    "pedestrian": ("pedestrian",),
}


def greedy_match(pred_xy: np.ndarray, scores: np.ndarray, gt_xy: np.ndarray, dist_th: float = 2.0) -> np.ndarray:
    """(N,) index of the GT each prediction takes (-1 = unmatched), by descending score, nearest free GT < dist_th."""
    match = np.full(len(pred_xy), -1)
    free = np.ones(len(gt_xy), bool)
    for i in np.argsort(-scores, kind="stable"):
        d = np.where(free, np.linalg.norm(gt_xy - pred_xy[i], axis=-1), np.inf)
        if len(d) and d.min() < dist_th:
            match[i] = int(d.argmin())
            free[match[i]] = False
    return match


def mode_errors(trajs: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[float, float, float]:
    """minADE, minFDE and the miss-defining min-over-modes max displacement for (K, T, 2) modes vs (T, 2) GT."""
    err = np.linalg.norm(trajs[:, valid] - gt[valid], axis=-1)  # (K, T_valid)
    best = int(err[:, -1].argmin())  # best mode by final displacement
    return float(err[best].mean()), float(err[best, -1]), float(err.max(1).min())


def motion_metrics(samples: list[dict], dist_th: float = 2.0, miss_th: float = 2.0) -> dict[str, dict[str, float]]:
    """``samples[i]``: ``pred_boxes`` (N, 7), ``pred_scores`` (N,), ``pred_labels`` (N,), ``pred_trajs``
    (N, K, T, 2); ``gt_boxes`` (M, 7), ``gt_labels`` (M,), ``gt_future`` (M, T, 2), ``gt_future_mask`` (M, T).

    Returns, per group, ``minADE``, ``minFDE``, ``MR`` (over matches with a valid future) and ``EPA``."""
    out = {}
    for group, names in MOTION_GROUPS.items():
        ids = [AGENT_CLASSES.index(n) for n in names]
        ade, fde, worst, hits, n_fp, n_gt = [], [], [], 0, 0, 0
        for i, s in enumerate(samples):
            p, g = np.isin(s["pred_labels"], ids), np.isin(s["gt_labels"], ids)
            if s["pred_trajs"].shape[:1] != s["pred_boxes"].shape[:1]:
                raise ValueError(f"motion_metrics: sample {i}: 'pred_trajs' and 'pred_boxes' differ in length")
            match = greedy_match(s["pred_boxes"][p, :2], s["pred_scores"][p], s["gt_boxes"][g, :2], dist_th)
            n_gt, n_fp = n_gt + int(g.sum()), n_fp + int((match < 0).sum())
            fut, mask = s["gt_future"][g], s["gt_future_mask"][g].astype(bool)
            for trajs, j in zip(s["pred_trajs"][p][match >= 0], match[match >= 0]):
                if mask[j].any():
                    a, f, w = mode_errors(trajs, fut[j], mask[j])
                    ade.append(a), fde.append(f), worst.append(w)
                    hits += f < miss_th
        mean = lambda x: float(np.mean(x)) if x else float("nan")  # noqa: E731
        out[group] = {
            "minADE": mean(ade),
            "minFDE": mean(fde),
            "MR": mean([w > miss_th for w in worst]),
            "EPA": (hits - 0.5 * n_fp) / n_gt if n_gt else float("nan"),
        }
    return out
