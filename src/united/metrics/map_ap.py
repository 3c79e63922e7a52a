"""Vectorised-map mAP with Chamfer-distance matching (MapTR protocol).

Polylines are resampled to 100 points by arc length; the Chamfer distance is (mean_a min_b + mean_b min_a) / 2.
Per class and threshold (0.5 / 1.0 / 1.5 m), predictions of the whole data set are taken by descending score;
each is a TP when its nearest GT (smallest Chamfer) of that sample is within the threshold and not yet taken
(mmdet/MapTR ``tpfp`` rule), and AP is the VOC 'area' under the monotone precision envelope.
mAP = mean over classes of the mean over thresholds; classes without any GT are left out of the mean (mmdet).
"""

from __future__ import annotations

import numpy as np

from united.data.geometry import resample_polyline
from united.data.schema import MAP_CLASSES

CHAMFER_THRESHOLDS: tuple[float, ...] = (0.5, 1.0, 1.5)
EVAL_POINTS = 100


def chamfer_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Na, Nb) symmetric Chamfer distances between (Na, P, 2) and (Nb, P, 2) polylines."""
    d = np.linalg.norm(a[:, None, :, None] - b[None, :, None], axis=-1)  # (Na, Nb, P, P)
    return (d.min(-1).mean(-1) + d.min(-2).mean(-1)) / 2


def _resample(lines: np.ndarray) -> np.ndarray:
    return (
        np.stack([resample_polyline(line, EVAL_POINTS) for line in lines])
        if len(lines)
        else np.zeros((0, EVAL_POINTS, 2))
    )


def average_precision_area(tp: np.ndarray, n_gt: int) -> float:
    """VOC 'area' AP of score-sorted TP flags."""
    tp_cum, fp_cum = np.cumsum(tp), np.cumsum(~tp)
    rec = np.concatenate([[0], tp_cum / max(n_gt, 1), [1]])
    prec = np.concatenate([[0], tp_cum / np.maximum(tp_cum + fp_cum, 1e-12), [0]])
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    step = np.flatnonzero(rec[1:] != rec[:-1])
    return float(np.sum((rec[step + 1] - rec[step]) * prec[step + 1]))


def _class_ap(preds: list[dict], gts: list[dict], cls: int) -> dict[float, float] | None:
    gt_lines = [_resample(g["lines"][g["labels"] == cls]) for g in gts]
    n_gt = sum(len(g) for g in gt_lines)
    if n_gt == 0:
        return None
    scores, sample, best, best_dist = [], [], [], []
    for i, p in enumerate(preds):
        keep = p["labels"] == cls
        lines = _resample(p["lines"][keep])
        cd = chamfer_matrix(lines, gt_lines[i]) if len(gt_lines[i]) else np.full((len(lines), 1), np.inf)
        scores.append(p["scores"][keep])
        sample.append(np.full(len(lines), i))
        best.append(cd.argmin(1) if len(lines) else np.zeros(0, np.int64))
        best_dist.append(cd.min(1) if len(lines) else np.zeros(0))
    order = np.argsort(-np.concatenate(scores), kind="stable")
    sample, best, best_dist = (np.concatenate(x)[order] for x in (sample, best, best_dist))
    aps = {}
    for th in CHAMFER_THRESHOLDS:
        taken, tp = set(), np.zeros(len(order), bool)
        for k in range(len(order)):
            key = (sample[k], best[k])
            if best_dist[k] <= th and key not in taken:
                taken.add(key)
                tp[k] = True
        aps[th] = average_precision_area(tp, n_gt)
    return aps


def _check(samples: list[dict], what: str, need_scores: bool) -> None:
    for i, s in enumerate(samples):
        if need_scores and "scores" not in s:
            raise ValueError(f"chamfer_map_ap: {what}[{i}] has no 'scores'")
        if len(s["lines"]) != len(s["labels"]):
            raise ValueError(f"chamfer_map_ap: {what}[{i}] 'lines' and 'labels' differ in length")


def chamfer_map_ap(preds: list[dict], gts: list[dict]) -> dict:
    """``preds[i]``: ``lines`` (N, P, 2), ``scores`` (N,), ``labels`` (N,) into MAP_CLASSES; ``gts[i]``: lines, labels.

    Returns ``mAP`` and ``ap[class][threshold]`` (None for classes without GT)."""
    if len(preds) != len(gts):
        raise ValueError(f"chamfer_map_ap: {len(preds)} prediction samples but {len(gts)} GT samples")
    _check(preds, "preds", True)
    _check(gts, "gts", False)
    arr = lambda s: {k: np.asarray(v) for k, v in s.items()}  # noqa: E731
    preds, gts = [arr(p) for p in preds], [arr(g) for g in gts]
    ap = {name: _class_ap(preds, gts, c) for c, name in enumerate(MAP_CLASSES)}
    present = [np.mean(list(v.values())) for v in ap.values() if v is not None]
    return {"mAP": float(np.mean(present)) if present else float("nan"), "ap": ap}
