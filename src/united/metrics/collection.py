"""torchmetrics wrappers: ``update`` per batch, ``compute`` at epoch end, states synchronised under DDP.

AP-style metrics need global matching, so they keep ``cat`` list states of per-box rows tagged with a per-sample
key; at compute, a sample seen twice (DDP sampler padding) keeps only its first copy (smallest key).
"""

from __future__ import annotations

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from united.metrics.detection import BoxSet, nuscenes_detection
from united.metrics.planning import STEPS, planning_errors, summarise


def _rank() -> int:
    return torch.distributed.get_rank() if torch.distributed.is_available() and torch.distributed.is_initialized() else 0


class DetectionMAP(Metric):
    """nuScenes mAP / NDS over the epoch. Rows: key, x, y, z, l, w, h, yaw, vx, vy, label, score."""

    full_state_update = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.add_state("pred_rows", default=[], dist_reduce_fx="cat")
        self.add_state("gt_rows", default=[], dist_reduce_fx="cat")
        self.add_state("samples", default=[], dist_reduce_fx="cat")  # (S, 2) sample_index, key
        self._n_seen = 0

    def _keys(self, n: int) -> torch.Tensor:
        keys = torch.arange(self._n_seen, self._n_seen + n, dtype=torch.float64) + _rank() * 1e9
        self._n_seen += n
        return keys

    @staticmethod
    def _rows(key, boxes, velocity, labels, scores, valid) -> torch.Tensor:
        """(Nvalid, 12) float64 rows of one sample."""
        n = int(valid.sum())
        cols = [key.expand(n, 1), boxes[valid], velocity[valid], labels[valid, None].double(), scores[valid, None]]
        return torch.cat([c.double() for c in cols], 1)

    def update(self, pred: dict, batch: dict) -> None:
        """``pred``: ``boxes`` (B,N,7), ``velocity`` (B,N,2), ``labels`` (B,N), ``scores`` (B,N), ``mask`` (B,N);
        ``batch``: the batch contract (gt_boxes, gt_velocity, gt_labels, gt_agent_mask, sample_index)."""
        keys = self._keys(len(batch["sample_index"]))
        for b, key in enumerate(keys):
            k = key.view(1, 1)
            self.pred_rows.append(self._rows(k, pred["boxes"][b], pred["velocity"][b], pred["labels"][b],
                                             pred["scores"][b], pred["mask"][b].bool()))
            gt_valid = batch["gt_agent_mask"][b].bool()
            self.gt_rows.append(self._rows(k, batch["gt_boxes"][b], batch["gt_velocity"][b], batch["gt_labels"][b],
                                           torch.zeros_like(batch["gt_labels"][b], dtype=torch.float64), gt_valid))
        self.samples.append(torch.stack([batch["sample_index"].double().cpu(), keys], 1))

    def compute(self) -> dict:
        samples = dim_zero_cat(self.samples).cpu().numpy()
        first = {}
        for idx, key in sorted(samples.tolist(), key=lambda s: s[1]):
            first.setdefault(idx, key)
        preds, gts = dim_zero_cat(self.pred_rows).cpu().numpy(), dim_zero_cat(self.gt_rows).cpu().numpy()
        to_set = lambda r, s: BoxSet(r[:, 1:8], r[:, 8:10], r[:, 10].astype(np.int64), s)  # noqa: E731
        keys = sorted(first.values())
        res = nuscenes_detection([to_set(preds[preds[:, 0] == k], preds[preds[:, 0] == k, 11]) for k in keys],
                                 [to_set(gts[gts[:, 0] == k], None) for k in keys])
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
            res = planning_errors(plan[b].detach().cpu().double().numpy(), np_("gt_plan")[b], np_("gt_plan_mask")[b],
                                  np_("gt_boxes")[b][valid], np_("gt_agent_future")[b][valid],
                                  np_("gt_agent_future_mask")[b][valid])
            if res is not None:
                self.l2_sum += torch.as_tensor(res[0], dtype=torch.float64, device=self.l2_sum.device)
                self.collision_sum += torch.as_tensor(res[1], dtype=torch.float64, device=self.l2_sum.device)
                self.count += 1

    def compute(self) -> dict:
        n = self.count.clamp(min=1)
        # summarise takes per-sample rows; one row of per-step means gives the same per-step averages
        out = summarise((self.l2_sum / n).cpu().numpy()[None], (self.collision_sum / n).cpu().numpy()[None])
        return {k: torch.tensor(v) for k, v in out.items()}
