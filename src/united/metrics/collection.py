"""torchmetrics wrappers: ``update`` per batch, ``compute`` at epoch end, states synchronised under DDP.

AP-style metrics need global matching, so they keep ``cat`` list states of per-box rows tagged with a per-sample
key; at compute, a sample seen twice (DDP sampler padding) keeps only its first copy (smallest key).
"""

from __future__ import annotations

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from united.data.schema import AGENT_CLASSES
from united.metrics.detection import TP_METRICS, BoxSet, DetectionConfig, nuscenes_detection
from united.metrics.map_ap import chamfer_map_ap
from united.metrics.motion import motion_metrics
from united.metrics.planning import STEPS, planning_errors, summarise
from united.metrics.tracking import CenterPointTracker, TrackFrame, nuscenes_tracking


def _rank() -> int:
    return (
        torch.distributed.get_rank() if torch.distributed.is_available() and torch.distributed.is_initialized() else 0
    )


CLASS_CHOICES = ("all", "present")


def class_mean_scores(res: dict, names: list[str], cfg: DetectionConfig | None = None) -> dict[str, float]:
    """mAP and NDS of a ``nuscenes_detection`` result averaged over the classes ``names`` only (its own formulas)."""
    cfg = cfg or DetectionConfig()
    m_ap = float(np.mean([np.mean(list(res["ap"][c].values())) for c in names]))
    errors = [float(np.nanmean([res["label_tp_errors"][c][m] for c in names])) for m in TP_METRICS]
    tp_scores = [max(0.0, 1.0 - e) for e in errors]
    return {"mAP": m_ap, "NDS": (cfg.mean_ap_weight * m_ap + sum(tp_scores)) / (cfg.mean_ap_weight + len(TP_METRICS))}


class DetectionMAP(Metric):
    """nuScenes mAP / NDS over the epoch. Rows: key, x, y, z, l, w, h, yaw, vx, vy, label, score, GT attribute.

    ``classes="all"``: the devkit's mean over all ten classes, a class without GT counting AP 0 (nuScenes, where
    every class has GT in val). ``"present"``: the mean over the classes with GT in the evaluated split, as the
    map AP and mmdet do, for datasets that define fewer classes: the synthetic world has 6 of the 10, and "all"
    caps a perfect detector there at 0.6."""

    full_state_update = False

    def __init__(self, classes: str = "all", **kwargs):
        super().__init__(**kwargs)
        if classes not in CLASS_CHOICES:
            raise ValueError(f"DetectionMAP(classes={classes!r}); choose one of {CLASS_CHOICES}")
        self.classes = classes
        self.add_state("pred_rows", default=[], dist_reduce_fx="cat")
        self.add_state("gt_rows", default=[], dist_reduce_fx="cat")
        self.add_state("samples", default=[], dist_reduce_fx="cat")  # (S, 2) sample_index, key
        self._n_seen = 0

    def _keys(self, n: int) -> torch.Tensor:
        keys = torch.arange(self._n_seen, self._n_seen + n, dtype=torch.float64) + _rank() * 1e9
        self._n_seen += n
        return keys

    @staticmethod
    def _rows(key, boxes, velocity, labels, scores, valid, attributes) -> torch.Tensor:
        """(Nvalid, 13) float64 rows of one sample."""
        n = int(valid.sum())
        cols = [
            key.expand(n, 1),
            boxes[valid],
            velocity[valid],
            labels[valid, None].double(),
            scores[valid, None],
            attributes[valid, None],
        ]
        return torch.cat([c.double() for c in cols], 1)

    def update(self, pred: dict, batch: dict) -> None:
        """``pred``: ``boxes`` (B,N,7), ``velocity`` (B,N,2), ``labels`` (B,N), ``scores`` (B,N), ``mask`` (B,N);
        ``batch``: the batch contract (gt_boxes, gt_velocity, gt_labels, gt_agent_mask, sample_index)."""
        keys = self._keys(len(batch["sample_index"]))
        for b, key in enumerate(keys):
            k = key.view(1, 1)
            # predictions' attributes come from the submission rule (-1 here); GT's from the dataset, -1 none
            self.pred_rows.append(
                self._rows(
                    k,
                    pred["boxes"][b],
                    pred["velocity"][b],
                    pred["labels"][b],
                    pred["scores"][b],
                    pred["mask"][b].bool(),
                    torch.full_like(pred["labels"][b], -1),
                )
            )
            gt_attributes = (
                batch["gt_attributes"][b] if "gt_attributes" in batch else torch.full_like(batch["gt_labels"][b], -1)
            )
            self.gt_rows.append(
                self._rows(
                    k,
                    batch["gt_boxes"][b],
                    batch["gt_velocity"][b],
                    batch["gt_labels"][b],
                    torch.zeros_like(batch["gt_labels"][b], dtype=torch.float64),
                    batch["gt_agent_mask"][b].bool(),
                    gt_attributes,
                )
            )
        self.samples.append(torch.stack([batch["sample_index"].double().cpu(), keys], 1))

    def compute(self) -> dict:
        samples = dim_zero_cat(self.samples).cpu().numpy()
        first = {}
        for idx, key in sorted(samples.tolist(), key=lambda s: s[1]):
            first.setdefault(idx, key)
        preds, gts = dim_zero_cat(self.pred_rows).cpu().numpy(), dim_zero_cat(self.gt_rows).cpu().numpy()
        keys = sorted(first.values())
        pred_sets = [
            BoxSet(r[:, 1:8], r[:, 8:10], r[:, 10].astype(np.int64), r[:, 11])
            for r in (preds[preds[:, 0] == k] for k in keys)
        ]
        gt_sets = [
            BoxSet(r[:, 1:8], r[:, 8:10], r[:, 10].astype(np.int64), attributes=r[:, 12].astype(np.int64))
            for r in (gts[gts[:, 0] == k] for k in keys)
        ]
        res = nuscenes_detection(pred_sets, gt_sets)
        if self.classes == "present":
            cfg = DetectionConfig()
            seen = {int(c) for g in gt_sets for c in g.within_class_range(cfg.class_range).labels}
            names = [name for i, name in enumerate(AGENT_CLASSES) if i in seen]
            res = class_mean_scores(res, names, cfg) if names else {"mAP": float("nan"), "NDS": float("nan")}
        return {"mAP": torch.tensor(res["mAP"]), "NDS": torch.tensor(res["NDS"])}


class OpenLoopPlanning(Metric):
    """L2 / collision in both conventions; per-step sums are additive, so DDP sync is a plain sum."""

    full_state_update = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.add_state("l2_sum", default=torch.zeros(STEPS, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("collision_sum", default=torch.zeros(STEPS, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, plan: torch.Tensor, batch: dict) -> None:
        """``plan`` (B, T, 2|3) in the current ego frame; the batch's gt_plan and agent futures."""
        np_ = lambda k: batch[k].detach().cpu().numpy()  # noqa: E731
        for b in range(plan.shape[0]):
            valid = np_("gt_agent_mask")[b]
            res = planning_errors(
                plan[b].detach().cpu().double().numpy(),
                np_("gt_plan")[b],
                np_("gt_plan_mask")[b],
                np_("gt_boxes")[b][valid],
                np_("gt_agent_future")[b][valid],
                np_("gt_agent_future_mask")[b][valid],
            )
            if res is not None:
                self.l2_sum += torch.as_tensor(res[0], dtype=torch.float64, device=self.l2_sum.device)
                self.collision_sum += torch.as_tensor(res[1], dtype=torch.float64, device=self.l2_sum.device)
                self.count += 1

    def compute(self) -> dict:
        n = self.count.clamp(min=1)
        # summarise takes per-sample rows; one row of per-step means gives the same per-step averages
        out = summarise((self.l2_sum / n).cpu().numpy()[None], (self.collision_sum / n).cpu().numpy()[None])
        return {k: torch.tensor(v) for k, v in out.items()}


class SampleListMetric(Metric):
    """Keeps one numpy record per sample token; at ``compute`` the records of every rank are gathered
    (``all_gather_object``), de-duplicated by token and handed to ``evaluate``. For metrics whose official
    definition needs the whole split at once (AP curves, track interpolation)."""

    full_state_update = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.records: dict[str, dict] = {}

    def add(self, token: str, record: dict) -> None:
        self.records.setdefault(token, record)

    def update(self, *args, **kwargs) -> None:  # subclasses add records in their own update
        raise NotImplementedError

    def _gathered(self) -> list[dict]:
        records = dict(self.records)
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            parts = [None] * torch.distributed.get_world_size()
            torch.distributed.all_gather_object(parts, self.records)
            for part in parts:
                for token, record in part.items():
                    records.setdefault(token, record)
        return [records[t] for t in sorted(records)]

    def compute(self) -> dict:
        records = self._gathered()
        return self.evaluate(records) if records else {}

    def evaluate(self, records: list[dict]) -> dict:
        raise NotImplementedError

    def reset(self) -> None:
        super().reset()
        self.records = {}


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


class MapAP(SampleListMetric):
    """MapTR Chamfer mAP (0.5 / 1.0 / 1.5 m) over the map classes."""

    def update(self, pred: dict, batch: dict) -> None:
        """``pred``: ``points`` (B,N,P,2), ``scores`` (B,N), ``labels`` (B,N); GT from the batch contract."""
        for b, token in enumerate(batch["token"]):
            gt = _np(batch["gt_map_mask"][b]).astype(bool)
            self.add(
                token,
                {
                    "pred": {
                        "lines": _np(pred["points"][b]),
                        "scores": _np(pred["scores"][b]),
                        "labels": _np(pred["labels"][b]),
                    },
                    "gt": {"lines": _np(batch["gt_map_points"][b])[gt], "labels": _np(batch["gt_map_labels"][b])[gt]},
                },
            )

    def evaluate(self, records: list[dict]) -> dict:
        res = chamfer_map_ap([r["pred"] for r in records], [r["gt"] for r in records])
        out = {"mAP": res["mAP"]}
        for name, per_th in res["ap"].items():
            if per_th is not None:
                out[f"AP_{name}"] = float(np.mean(list(per_th.values())))
        return out


class MotionMetric(SampleListMetric):
    """minADE / minFDE / MR / EPA (UniAD protocol) for cars and pedestrians; detections with a score below
    ``score_threshold`` are left out first (the protocol evaluates confident detections)."""

    def __init__(self, score_threshold: float = 0.3, **kwargs):
        super().__init__(**kwargs)
        self.score_threshold = score_threshold

    def update(self, det: dict, motion: dict, batch: dict) -> None:
        for b, token in enumerate(batch["token"]):
            keep = _np(det["scores"][b]) >= self.score_threshold
            gt = _np(batch["gt_agent_mask"][b]).astype(bool)
            self.add(
                token,
                {
                    "pred_boxes": _np(det["boxes"][b])[keep],
                    "pred_scores": _np(det["scores"][b])[keep],
                    "pred_labels": _np(det["labels"][b])[keep],
                    "pred_trajs": _np(motion["trajs"][b])[keep],
                    "gt_boxes": _np(batch["gt_boxes"][b])[gt],
                    "gt_labels": _np(batch["gt_labels"][b])[gt],
                    "gt_future": _np(batch["gt_agent_future"][b])[gt],
                    "gt_future_mask": _np(batch["gt_agent_future_mask"][b])[gt],
                },
            )

    def evaluate(self, records: list[dict]) -> dict:
        res = motion_metrics(records)
        return {f"{group}_{k}": v for group, values in res.items() for k, v in values.items()}


class TrackingAMOTA(SampleListMetric):
    """nuScenes AMOTA / AMOTP of the CenterPoint tracker run over the streamed detections (frames must arrive
    in scene order, as the streaming DataModule delivers them)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tracker = CenterPointTracker()
        self.scene: str | None = None

    def update(self, det: dict, batch: dict) -> None:
        for b, token in enumerate(batch["token"]):
            if batch["scene"][b] != self.scene:
                self.tracker.reset()
                self.scene = batch["scene"][b]
            ego2global, timestamp = _np(batch["ego2global"][b, -1]), float(_np(batch["timestamp"][b, -1]))
            pred = self.tracker.update(
                BoxSet(_np(det["boxes"][b]), _np(det["velocity"][b]), _np(det["labels"][b]), _np(det["scores"][b])),
                ego2global,
                timestamp,
            )
            gt = _np(batch["gt_agent_mask"][b]).astype(bool)
            gt_set = BoxSet(
                _np(batch["gt_boxes"][b])[gt],
                _np(batch["gt_velocity"][b])[gt],
                _np(batch["gt_labels"][b])[gt],
                None,
                _np(batch["gt_track_ids"][b])[gt],
            )
            self.add(token, {"frame": TrackFrame(batch["scene"][b], timestamp, ego2global, pred, gt_set)})

    def evaluate(self, records: list[dict]) -> dict:
        res = nuscenes_tracking([r["frame"] for r in records])
        return {"AMOTA": res["AMOTA"], "AMOTP": res["AMOTP"]}

    def reset(self) -> None:
        super().reset()
        self.tracker.reset()
        self.scene = None


class PathSpeedErrors(Metric):
    """Bench2Drive decoupled planner, open loop: mean L2 of the distance-sampled path and mean absolute speed
    error of the profile, over valid GT points."""

    full_state_update = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in ("path_sum", "path_count", "speed_sum", "speed_count"):
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, path: torch.Tensor, speed: torch.Tensor, batch: dict) -> None:
        path_mask, speed_mask = batch["gt_path_mask"].bool(), batch["gt_speed_mask"].bool()
        path_err = (path[..., :2] - batch["gt_path"]).norm(dim=-1)
        speed_err = (speed - batch["gt_speed"]).abs()
        self.path_sum += path_err[path_mask].double().sum()
        self.path_count += path_mask.sum()
        self.speed_sum += speed_err[speed_mask].double().sum()
        self.speed_count += speed_mask.sum()

    def compute(self) -> dict:
        return {
            "path_l2": self.path_sum / self.path_count.clamp(min=1),
            "speed_mae": self.speed_sum / self.speed_count.clamp(min=1),
        }
