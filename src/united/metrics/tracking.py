"""3-D multi-object tracking: a CenterPoint-style tracker and nuScenes AMOTA / AMOTP.

The tracker (our design, model-agnostic): detections are back-projected by their velocity to the previous frame
and greedily associated, by descending score, to the nearest live track of the same class within a per-class
distance (CenterPoint's nuScenes values); unmatched tracks coast on their velocity for ``max_age`` frames.

The metric re-implements nuscenes-devkit 1.2 ``eval/tracking`` (track-score averaging, track interpolation,
40 recall thresholds from ``min_recall``, MOTAR / MOTP per threshold, worst values for unreached recalls); the
per-frame CLEAR-MOT association uses ``motmetrics`` (the devkit's own engine). Positions are compared in the
global frame (``ego2global``) because tracks are interpolated across frames.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from united.data.geometry import rotate_vectors, transform_points
from united.data.schema import AGENT_CLASSES
from united.metrics.detection import NUSC_CLASS_RANGE, BoxSet

TRACKING_CLASSES: tuple[str, ...] = ("bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck")
# CenterPoint's per-class association radius (m) on nuScenes; static classes get 1 m (our choice).
CENTERPOINT_MAX_DIST: dict[str, float] = {
    "car": 4.0,
    "truck": 4.0,
    "bus": 5.5,
    "trailer": 3.0,
    "construction_vehicle": 4.0,
    "pedestrian": 1.0,
    "motorcycle": 13.0,
    "bicycle": 3.0,
    "traffic_cone": 1.0,
    "barrier": 1.0,
}


class CenterPointTracker:
    """Assigns persistent ids to per-frame detections of one scene at a time (call ``reset`` per scene)."""

    def __init__(self, max_dist: dict[str, float] | None = None, max_age: int = 3):
        radius = max_dist or CENTERPOINT_MAX_DIST
        self.radius = np.array([radius[c] for c in AGENT_CLASSES])  # (C,)
        self.max_age = max_age
        self.next_id = 0
        self.reset()

    def reset(self) -> None:
        self.xy = np.zeros((0, 2))  # (K, 2) global track centres
        self.vel = np.zeros((0, 2))
        self.labels = np.zeros(0, np.int64)
        self.ids = np.zeros(0, np.int64)
        self.age = np.zeros(0, np.int64)  # frames since last match
        self.timestamp: float | None = None

    def update(self, dets: BoxSet, ego2global: np.ndarray, timestamp: float) -> BoxSet:
        """Return ``dets`` with ``track_ids`` (timestamp in seconds)."""
        dt = 0.0 if self.timestamp is None else timestamp - self.timestamp
        self.timestamp = timestamp
        xy = transform_points(dets.boxes[:, :2], ego2global)  # (N, 2)
        vel = rotate_vectors(dets.velocity, ego2global)
        match = self._associate(xy - vel * dt, dets.labels, dets.scores)  # (N,) track index or -1
        self.xy = self.xy + self.vel * dt  # unmatched tracks coast
        ids = np.where(match >= 0, self.ids[np.maximum(match, 0)] if len(self.ids) else -1, -1)
        new = match < 0
        ids[new] = np.arange(self.next_id, self.next_id + new.sum())
        self.next_id += int(new.sum())
        self._refresh(match, xy, vel, dets.labels, ids)
        return BoxSet(dets.boxes, dets.velocity, dets.labels, dets.scores, track_ids=ids)

    def _associate(self, xy_back: np.ndarray, labels: np.ndarray, scores: np.ndarray) -> np.ndarray:
        """Greedy by descending score: nearest free track of the same class within the class radius."""
        match = np.full(len(xy_back), -1)
        if len(self.ids) == 0:
            return match
        dist = np.linalg.norm(xy_back[:, None] - self.xy[None], axis=-1)  # (N, K)
        dist[(labels[:, None] != self.labels[None]) | (dist > self.radius[labels][:, None])] = np.inf
        for i in np.argsort(-scores, kind="stable"):
            j = int(np.argmin(dist[i]))
            if np.isfinite(dist[i, j]):
                match[i] = j
                dist[:, j] = np.inf
        return match

    def _refresh(self, match, xy, vel, labels, ids) -> None:
        """Matched and new tracks take the detection state; unmatched ones age and expire after ``max_age``."""
        unmatched = np.setdiff1d(np.arange(len(self.ids)), match[match >= 0])
        keep = unmatched[self.age[unmatched] + 1 < self.max_age]
        self.xy = np.concatenate([xy, self.xy[keep]])
        self.vel = np.concatenate([vel, self.vel[keep]])
        self.labels = np.concatenate([labels, self.labels[keep]])
        self.ids = np.concatenate([ids, self.ids[keep]])
        self.age = np.concatenate([np.zeros(len(ids), np.int64), self.age[keep] + 1])


@dataclass
class TrackFrame:
    """One evaluated frame: predictions (with ``scores`` and ``track_ids``) and GT (``track_ids``) in the ego frame."""

    scene: str
    timestamp: float
    ego2global: np.ndarray  # (4, 4)
    pred: BoxSet
    gt: BoxSet


@dataclass
class _Box:
    xy: np.ndarray  # (2,) global
    label: int
    track_id: str | int  # str from the input, int once indexed (pandas 3 rejects str ids in motmetrics' frames)
    score: float


@dataclass(frozen=True)
class TrackingConfig:
    """The devkit's ``tracking_nips_2019`` values used by AMOTA / AMOTP."""

    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    num_thresholds: int = 40
    worst_amota: float = 0.0
    worst_amotp: float = 2.0


def _to_boxes(frame: TrackFrame, which: str) -> list[_Box]:
    s = getattr(frame, which).within_class_range(NUSC_CLASS_RANGE)
    if s.track_ids is None:
        raise ValueError(f"nuscenes_tracking: frame {frame.scene}@{frame.timestamp}: '{which}' has no track_ids")
    xy = transform_points(s.boxes[:, :2], frame.ego2global)
    scores = s.scores if s.scores is not None else np.full(len(s), -1.0)
    return [_Box(xy[i], int(s.labels[i]), str(s.track_ids[i]), float(scores[i])) for i in range(len(s))]


def _interpolate(track_frames: dict[float, list[_Box]]) -> None:
    """Fill holes inside each track with the devkit's weights ((1 - r) * left + r * right, r = (t_r - t) / gap)."""
    by_id: dict[str, list[tuple[float, _Box]]] = defaultdict(list)
    for t, boxes in track_frames.items():
        for b in boxes:
            by_id[b.track_id].append((t, b))
    for t in list(track_frames):
        for track in by_id.values():
            times = [u for u, _ in track]
            if times[0] < t < times[-1] and t not in times:
                right = next(k for k, u in enumerate(times) if u > t)
                (tl, left), (tr, rb) = track[right - 1], track[right]
                r = (tr - t) / (tr - tl)
                track_frames[t].append(
                    _Box((1 - r) * left.xy + r * rb.xy, rb.label, rb.track_id, (1 - r) * left.score + r * rb.score)
                )


def _scene_tracks(frames: list[TrackFrame], which: str) -> dict[str, dict[float, list[_Box]]]:
    """{scene: {timestamp: boxes}} in time order; predictions get their track's mean score (devkit)."""
    tracks: dict[str, dict[float, list[_Box]]] = defaultdict(dict)
    for f in sorted(frames, key=lambda f: (f.scene, f.timestamp)):
        tracks[f.scene][f.timestamp] = _to_boxes(f, which)
    for scene in tracks.values():
        if which == "pred":
            per_id = defaultdict(list)
            for b in (b for boxes in scene.values() for b in boxes):
                per_id[b.track_id].append(b.score)
            for b in (b for boxes in scene.values() for b in boxes):
                b.score = float(np.mean(per_id[b.track_id]))
        _interpolate(scene)
    index: dict[str, int] = {}
    for b in (b for scene in tracks.values() for boxes in scene.values() for b in boxes):
        b.track_id = index.setdefault(b.track_id, len(index))
    return tracks


class _ClassEvaluation:
    """AMOTA / AMOTP of one class (devkit ``TrackingEvaluation``)."""

    def __init__(self, gt, pred, cls: int, cfg: TrackingConfig):
        self.gt, self.pred, self.cls, self.cfg = gt, pred, cls, cfg

    def accumulate(self, threshold: float | None) -> tuple[dict[str, float], list[float]]:
        """CLEAR-MOT event counts summed over scenes at a score threshold; also the scores of MATCH predictions."""
        import motmetrics as mm

        totals: dict[str, float] = defaultdict(float)
        scores: list[float] = []
        for scene, frames in self.gt.items():
            acc, frame_id = mm.MOTAccumulator(), 0
            for t, gt_boxes in frames.items():
                g = [b for b in gt_boxes if b.label == self.cls]
                p = [
                    b
                    for b in self.pred[scene].get(t, [])
                    if b.label == self.cls and (threshold is None or b.score >= threshold)
                ]
                if not g and not p:
                    continue
                dist = (
                    np.linalg.norm(np.array([b.xy for b in g])[:, None] - np.array([b.xy for b in p])[None], axis=-1)
                    if g and p
                    else np.ones((0, 0))
                )
                dist[dist >= self.cfg.dist_th_tp] = np.nan
                acc.update([b.track_id for b in g], [b.track_id for b in p], dist, frameid=frame_id)
                if threshold is None:
                    ev = acc.events.loc[frame_id]
                    matched = set(ev[ev.Type == "MATCH"].HId.values)
                    scores += [b.score for b in p if b.track_id in matched]
                frame_id += 1
            if frame_id:
                noraw = mm.metrics.events_to_df_map(acc.events).noraw  # the events motmetrics' metrics count
                for kind in ("MATCH", "SWITCH", "MISS", "FP"):
                    totals[kind] += float((noraw.Type == kind).sum())
                totals["D"] += float(noraw.D.sum())  # NaN for misses / FPs: skipped
        return totals, scores

    def thresholds(self, n_gt: int) -> np.ndarray:
        """Score thresholds reaching the recalls linspace(min_recall, 1, 40); NaN where never reached."""
        _, scores = self.accumulate(None)
        if not scores:
            return np.full(self.cfg.num_thresholds, np.nan)
        scores = np.sort(scores)[::-1]
        rec = np.arange(1, len(scores) + 1) / n_gt
        rec_interp = np.linspace(self.cfg.min_recall, 1, self.cfg.num_thresholds).round(12)
        th = np.interp(rec_interp, rec, scores, right=0)
        th[rec_interp > rec.max()] = np.nan
        return th

    def motar_motp(self, threshold: float) -> tuple[float, float]:
        """MOTAR (devkit ``motar``, alpha 1) and MOTP at one threshold; NaN when nothing is matched."""
        c, _ = self.accumulate(threshold)
        matches, n_obj = c["MATCH"], c["MATCH"] + c["SWITCH"] + c["MISS"]
        errors = c["MISS"] + c["SWITCH"] + c["FP"] - (1 - matches / n_obj) * n_obj
        motar = np.nan if matches == 0 else max(0.0, 1 - errors / matches)
        n_det = matches + c["SWITCH"]
        return motar, (np.nan if n_det == 0 else c["D"] / n_det)

    def amota_amotp(self) -> tuple[float, float]:
        n_gt = sum(b.label == self.cls for frames in self.gt.values() for boxes in frames.values() for b in boxes)
        if n_gt == 0:
            return np.nan, np.nan  # classes without GT are skipped by the mean over classes
        th = self.thresholds(n_gt)
        values = {t: self.motar_motp(t) for t in np.unique(th[~np.isnan(th)])}
        per_th = np.array([values.get(t, (np.nan, np.nan)) for t in th])  # (40, 2), repeats duplicated thresholds
        motar = np.where(np.isnan(per_th[:, 0]), self.cfg.worst_amota, per_th[:, 0])
        motp = np.where(np.isnan(per_th[:, 1]), self.cfg.worst_amotp, per_th[:, 1])
        return float(motar.mean()), float(motp.mean())


def nuscenes_tracking(frames: list[TrackFrame], cfg: TrackingConfig = TrackingConfig()) -> dict:
    """AMOTA and AMOTP (mean over the tracking classes that have GT) plus the per-class values."""
    gt, pred = _scene_tracks(frames, "gt"), _scene_tracks(frames, "pred")
    per_class = {
        name: _ClassEvaluation(gt, pred, AGENT_CLASSES.index(name), cfg).amota_amotp() for name in TRACKING_CLASSES
    }
    amota = [v[0] for v in per_class.values()]
    amotp = [v[1] for v in per_class.values()]
    return {
        "AMOTA": float(np.nanmean(amota)),
        "AMOTP": float(np.nanmean(amotp)),
        "label_amota": {c: v[0] for c, v in per_class.items()},
        "label_amotp": {c: v[1] for c, v in per_class.items()},
    }
