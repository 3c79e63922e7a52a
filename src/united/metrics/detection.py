"""nuScenes detection metrics (mAP, TP errors, NDS) on ego-frame boxes of any dataset.

Follows nuscenes-devkit 1.2 ``eval/detection/algo.py`` step by step, so that on nuScenes the numbers equal the
official ``DetectionEval`` (checked by ``tests/metrics/test_detection.py``). Centre distances, yaw differences and
velocity errors do not change under the rigid ego->global transform, so ego-frame inputs give the global result.

Attributes (AAE): GT carries the dataset's attribute (nuScenes' ``attribute_tokens``; index into ATTRIBUTES, -1
none); predictions get theirs by the rule the field submits with (mmdet3d / BEVFormer ``NuScenesDataset``
``_format_bbox``: per class a stopped and a moving attribute, moving above 0.2 m/s), unless they bring their own.
A GT box without attribute scores ``attr_acc = NaN`` as in the devkit (datasets without attributes: AAE 1).
Not reproduced (a loader concern): the lidar/radar point-count filter and the bike-rack filter of ``filter_eval_boxes``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from united.data.schema import AGENT_CLASSES

NUSC_CLASS_RANGE: dict[str, float] = {
    "car": 50.0,
    "truck": 50.0,
    "bus": 50.0,
    "trailer": 50.0,
    "construction_vehicle": 50.0,
    "pedestrian": 40.0,
    "motorcycle": 40.0,
    "bicycle": 40.0,
    "traffic_cone": 30.0,
    "barrier": 30.0,
}
TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
# TP errors the devkit leaves undefined (NaN) per class.
NAN_TP_METRICS: dict[str, tuple[str, ...]] = {
    "traffic_cone": ("attr_err", "vel_err", "orient_err"),
    "barrier": ("attr_err", "vel_err"),
}
N_RECALL = 101  # recall interpolation points of the devkit
# nuscenes-devkit eval/detection/constants.py ATTRIBUTE_NAMES
ATTRIBUTES: tuple[str, ...] = (
    "pedestrian.moving",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "cycle.with_rider",
    "cycle.without_rider",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)
# (stopped, moving) attribute per class of mmdet3d's / BEVFormer's submissions; None: no attribute
_RULE = {
    "car": ("vehicle.parked", "vehicle.moving"),
    "truck": ("vehicle.parked", "vehicle.moving"),
    "trailer": ("vehicle.parked", "vehicle.moving"),
    "construction_vehicle": ("vehicle.parked", "vehicle.moving"),
    "bus": ("vehicle.stopped", "vehicle.moving"),
    "pedestrian": ("pedestrian.standing", "pedestrian.moving"),
    "motorcycle": ("cycle.without_rider", "cycle.with_rider"),
    "bicycle": ("cycle.without_rider", "cycle.with_rider"),
    "traffic_cone": (None, None),
    "barrier": (None, None),
}
MOVING_SPEED = 0.2  # m/s
_RULE_INDEX = np.array([[-1 if a is None else ATTRIBUTES.index(a) for a in _RULE[c]] for c in AGENT_CLASSES])


def attribute_name(index: int) -> str:
    """Devkit attribute name of an ATTRIBUTES index ('' for -1)."""
    return "" if index < 0 else ATTRIBUTES[index]


def predicted_attributes(labels: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(N,) ATTRIBUTES indices by the submission rule: the class's moving attribute above MOVING_SPEED."""
    moving = np.hypot(*np.asarray(velocity, np.float64).reshape(-1, 2).T) > MOVING_SPEED
    return _RULE_INDEX[np.asarray(labels, np.int64), moving.astype(np.int64)]


@dataclass
class BoxSet:
    """Boxes of one sample in its ego frame; ``scores`` is None for GT, ``track_ids`` only for tracking;
    ``attributes`` index ATTRIBUTES (-1 none): GT's from the dataset (None: none), predictions' by default from
    ``predicted_attributes``."""

    boxes: np.ndarray  # (N, 7) x, y, z, l, w, h, yaw
    velocity: np.ndarray  # (N, 2)
    labels: np.ndarray  # (N,) index into AGENT_CLASSES
    scores: np.ndarray | None = None  # (N,)
    track_ids: np.ndarray | None = None  # (N,)
    attributes: np.ndarray | None = None  # (N,)

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, np.float64).reshape(-1, 7)
        n = len(self.boxes)
        self.velocity = np.asarray(self.velocity, np.float64).reshape(n, 2)
        self.labels = np.asarray(self.labels, np.int64).reshape(n)
        if self.scores is not None:
            self.scores = np.asarray(self.scores, np.float64).reshape(n)
        if self.track_ids is not None:
            self.track_ids = np.asarray(self.track_ids).reshape(n)
        if self.attributes is None and self.scores is not None:
            self.attributes = predicted_attributes(self.labels, self.velocity) if n else np.zeros(0, np.int64)
        if self.attributes is not None:
            self.attributes = np.asarray(self.attributes, np.int64).reshape(n)
            if n and (self.attributes.min() < -1 or self.attributes.max() >= len(ATTRIBUTES)):
                raise ValueError(
                    f"BoxSet.attributes must index ATTRIBUTES (or be -1), got {sorted(set(self.attributes.tolist()))}"
                )
        if n and (self.labels.min() < 0 or self.labels.max() >= len(AGENT_CLASSES)):
            raise ValueError(
                f"BoxSet.labels must index AGENT_CLASSES (0..{len(AGENT_CLASSES) - 1}), got "
                f"{sorted(set(self.labels.tolist()))}"
            )
        if n and np.any(self.boxes[:, 3:6] <= 0):
            raise ValueError("BoxSet.boxes: sizes l, w, h must be > 0")

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep: np.ndarray) -> BoxSet:
        opt = lambda a: None if a is None else a[keep]  # noqa: E731
        return BoxSet(
            self.boxes[keep],
            self.velocity[keep],
            self.labels[keep],
            opt(self.scores),
            opt(self.track_ids),
            opt(self.attributes),
        )

    def within_class_range(self, class_range: dict[str, float]) -> BoxSet:
        """Drop boxes beyond their class range (xy distance to the ego origin), as ``filter_eval_boxes``."""
        max_dist = np.array([class_range[c] for c in AGENT_CLASSES])[self.labels]
        return self.select(np.hypot(self.boxes[:, 0], self.boxes[:, 1]) < max_dist)


@dataclass(frozen=True)
class DetectionConfig:
    """The devkit's ``detection_cvpr_2019`` configuration."""

    class_range: dict[str, float] = field(default_factory=lambda: dict(NUSC_CLASS_RANGE))
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5.0


@dataclass
class MetricCurve:
    """Per-class, per-threshold curves on the 101 recall points (the devkit's ``DetectionMetricData``)."""

    precision: np.ndarray  # (101,)
    confidence: np.ndarray  # (101,)
    errors: dict[str, np.ndarray]  # TP metric -> (101,)

    @classmethod
    def no_predictions(cls) -> MetricCurve:
        return cls(np.zeros(N_RECALL), np.zeros(N_RECALL), {m: np.ones(N_RECALL) for m in TP_METRICS})

    @property
    def max_recall_ind(self) -> int:
        nonzero = np.nonzero(self.confidence)[0]
        return int(nonzero[-1]) if len(nonzero) else 0


def angle_diff(x: np.ndarray, y: np.ndarray, period: float) -> np.ndarray:
    """Smallest signed angle from y to x modulo ``period`` (devkit ``angle_diff``)."""
    diff = (x - y + period / 2) % period - period / 2
    return np.where(diff > np.pi, diff - 2 * np.pi, diff)


def scale_iou(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """IoU of (N, 3) sizes of aligned, co-centred boxes."""
    inter = np.prod(np.minimum(size_a, size_b), -1)
    return inter / (np.prod(size_a, -1) + np.prod(size_b, -1) - inter)


def cummean(x: np.ndarray) -> np.ndarray:
    """NaN-aware running mean; all-NaN gives ones (devkit ``cummean``)."""
    if np.all(np.isnan(x)):
        return np.ones(len(x))
    total, count = np.nancumsum(x), np.cumsum(~np.isnan(x))
    return np.divide(total, count, out=np.zeros_like(total), where=count != 0)


def _flatten(samples: list[BoxSet], cls: int) -> tuple[np.ndarray, BoxSet]:
    """Boxes of one class from all samples, with the sample index of each (in input order)."""
    sample_idx = np.concatenate([np.full(int((s.labels == cls).sum()), i) for i, s in enumerate(samples)] + [[]])
    parts = [s.select(s.labels == cls) for s in samples]
    cat = lambda key: np.concatenate([getattr(p, key) for p in parts])  # noqa: E731
    attributes = np.concatenate([np.full(len(p), -1) if p.attributes is None else p.attributes for p in parts])
    flat = BoxSet(
        cat("boxes"),
        cat("velocity"),
        cat("labels"),
        None if samples[0].scores is None else cat("scores"),
        attributes=attributes,
    )
    return sample_idx.astype(np.int64), flat


def accumulate(preds: list[BoxSet], gts: list[BoxSet], cls: int, dist_th: float) -> MetricCurve:
    """Greedy matching by descending score over the whole data set, then the 101-point curves."""
    gt_sample, gt = _flatten(gts, cls)
    if len(gt) == 0:
        return MetricCurve.no_predictions()
    pred_sample, pred = _flatten(preds, cls)
    order = np.lexsort((np.arange(len(pred)), pred.scores))[::-1]  # score desc, ties: later box first (devkit)
    taken = np.zeros(len(gt), bool)
    is_tp = np.zeros(len(order), bool)
    match_gt = []
    for rank, p in enumerate(order):
        cand = np.flatnonzero((gt_sample == pred_sample[p]) & ~taken)
        if len(cand) == 0:
            continue
        dist = np.hypot(*(gt.boxes[cand, :2] - pred.boxes[p, :2]).T)
        best = int(np.argmin(dist))
        if dist[best] < dist_th:
            taken[cand[best]] = is_tp[rank] = True
            match_gt.append(cand[best])
    if not match_gt:
        return MetricCurve.no_predictions()
    return _curves(pred.select(order), gt.select(np.array(match_gt)), is_tp, len(gt), AGENT_CLASSES[cls])


def _curves(pred: BoxSet, gt_matched: BoxSet, is_tp: np.ndarray, n_gt: int, name: str) -> MetricCurve:
    """Interpolate precision, confidence and running-mean TP errors at 101 recall points."""
    tp, fp = np.cumsum(is_tp).astype(float), np.cumsum(~is_tp).astype(float)
    rec_interp = np.linspace(0, 1, N_RECALL)
    precision = np.interp(rec_interp, tp / n_gt, tp / (tp + fp), right=0)
    confidence = np.interp(rec_interp, tp / n_gt, pred.scores, right=0)
    p = pred.select(is_tp)
    period = np.pi if name == "barrier" else 2 * np.pi
    raw = {
        "trans_err": np.hypot(*(gt_matched.boxes[:, :2] - p.boxes[:, :2]).T),
        "vel_err": np.linalg.norm(gt_matched.velocity - p.velocity, axis=-1),
        "scale_err": 1 - scale_iou(gt_matched.boxes[:, 3:6], p.boxes[:, 3:6]),
        "orient_err": np.abs(angle_diff(gt_matched.boxes[:, 6], p.boxes[:, 6], period)),
        # 1 - attr_acc; the devkit's attr_acc is NaN for GT without attribute
        "attr_err": np.where(gt_matched.attributes >= 0, (gt_matched.attributes != p.attributes).astype(float), np.nan),
    }
    errors = {m: np.interp(confidence[::-1], p.scores[::-1], cummean(v)[::-1])[::-1] for m, v in raw.items()}
    return MetricCurve(precision, confidence, errors)


def calc_ap(curve: MetricCurve, min_recall: float, min_precision: float) -> float:
    prec = curve.precision[round(100 * min_recall) + 1 :] - min_precision  # drop the min-recall bin
    return float(np.mean(np.clip(prec, 0, None))) / (1.0 - min_precision)


def calc_tp(curve: MetricCurve, min_recall: float, metric: str) -> float:
    first, last = round(100 * min_recall) + 1, curve.max_recall_ind
    return 1.0 if last < first else float(np.mean(curve.errors[metric][first : last + 1]))


def _check_inputs(preds: list[BoxSet], gts: list[BoxSet], cfg: DetectionConfig) -> None:
    if len(preds) != len(gts):
        raise ValueError(f"nuscenes_detection: {len(preds)} prediction samples but {len(gts)} GT samples")
    for i, p in enumerate(preds):
        if p.scores is None:
            raise ValueError(f"nuscenes_detection: predictions of sample {i} have no scores")
        if len(p) > cfg.max_boxes_per_sample:
            raise ValueError(
                f"nuscenes_detection: sample {i} has {len(p)} boxes > max_boxes_per_sample {cfg.max_boxes_per_sample}"
            )


def nuscenes_detection(preds: list[BoxSet], gts: list[BoxSet], cfg: DetectionConfig = DetectionConfig()) -> dict:
    """mAP, NDS, per-class AP per distance threshold and the five TP errors (nuScenes definition).

    ``preds[i]`` and ``gts[i]`` are the same sample. Returns ``mAP``, ``NDS``, ``ap[class][dist_th]``,
    ``tp_errors[metric]`` (mean over classes, NaN-skipping), ``label_tp_errors[class][metric]``."""
    _check_inputs(preds, gts, cfg)
    preds = [p.within_class_range(cfg.class_range) for p in preds]
    gts = [g.within_class_range(cfg.class_range) for g in gts]
    ap, label_tp = {}, {}
    for cls, name in enumerate(AGENT_CLASSES):
        curves = {th: accumulate(preds, gts, cls, th) for th in cfg.dist_ths}
        ap[name] = {th: calc_ap(c, cfg.min_recall, cfg.min_precision) for th, c in curves.items()}
        tp_curve = curves[cfg.dist_th_tp] if cfg.dist_th_tp in curves else accumulate(preds, gts, cls, cfg.dist_th_tp)
        label_tp[name] = {
            m: np.nan if m in NAN_TP_METRICS.get(name, ()) else calc_tp(tp_curve, cfg.min_recall, m) for m in TP_METRICS
        }
    m_ap = float(np.mean([np.mean(list(d.values())) for d in ap.values()]))  # absent classes count as AP 0
    tp_errors = {m: float(np.nanmean([label_tp[c][m] for c in AGENT_CLASSES])) for m in TP_METRICS}
    tp_scores = {m: max(0.0, 1.0 - e) for m, e in tp_errors.items()}
    nds = (cfg.mean_ap_weight * m_ap + sum(tp_scores.values())) / (cfg.mean_ap_weight + len(TP_METRICS))
    return {"mAP": m_ap, "NDS": float(nds), "ap": ap, "tp_errors": tp_errors, "label_tp_errors": label_tp}
