"""UniTeD training objective (appendix "Training Objective"; SparseDrive stage-2 weights,
projects/configs/sparsedrive_small_stage2.py).

Every term is summed over decoder blocks and returned on its own (``det/cls`` ...) next to the total ``loss``.
Choices where the paper is silent: yawness uses a Gaussian focal loss on the binary target
[cos(pred yaw - gt yaw) > 0] (Sparse4D); box L1 uses SparseDrive's reg weights [2, 2, 2, 1 x 7] on the 10 encoded
dims; losses are normalised by the number of matched GT (detection, map, motion) or of supervised samples (plan).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from united.model.matching import focal_cost, hungarian, map_permutations, min_order_l1, nearest_anchor
from united.model.normalize import COS_YAW, SIN_YAW, AnchorNormalizer, encode_box

BOX_REG_WEIGHTS = (2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
BOX_COST_WEIGHTS = (2.0, 2.0, 2.0, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0)  # SparseDrive: yaw and velocity not in the cost


def sigmoid_focal_loss(
    logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> torch.Tensor:
    """Summed RetinaNet focal loss; target in {0, 1} with the shape of logits."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    alpha_t = alpha * target + (1 - alpha) * (1 - target)
    return (alpha_t * (1 - p_t) ** gamma * ce).sum()


def gaussian_focal_loss(
    logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, gamma: float = 4.0
) -> torch.Tensor:
    """Summed CornerNet/mmdet Gaussian focal loss on sigmoid(logits); target in [0, 1]."""
    p = logits.sigmoid().clamp(1e-6, 1 - 1e-6)
    pos = -(p.log()) * (1 - p) ** alpha * (target == 1)
    neg = -((1 - p).log()) * p**alpha * (1 - target) ** gamma
    return (pos + neg).sum()


def one_hot_like(logits: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    target = torch.zeros_like(logits)
    target[rows, cols] = 1.0
    return target


class UniTeDCriterion(nn.Module):
    """Matching + losses over the per-block outputs of the decoder(s).

    ``blocks``: one dict per decoder block with task entries ``agent`` {logits (B,Na,K), anchor (B,Na,11),
    quality (B,Na,2)}, ``motion`` {trajs (B,Na,M,12,2), logits (B,Na,M)}, ``map`` {logits (B,Nm,3), anchor
    (B,Nm,20,2)} and one entry per planning group {logits (B,Np,1), anchor (B,Np,P,2)}. Each task's loss is the
    method its ``TaskSpec.loss`` names, called as ``loss(criterion, name, block, batch, prior)``.
    """

    def __init__(self, normalizer: AnchorNormalizer, tasks, weights: dict[str, float]):
        """tasks: the model's TaskSpecs; weights: loss term -> weight (conf/model/net/paper.yaml ``loss_weights``),
        a planning group's terms defaulting to the weights of "plan"."""
        super().__init__()
        self.normalizer = normalizer
        self.tasks = tuple(tasks)
        self.spaces = {spec.name: spec.space for spec in self.tasks}  # the normaliser range of each task
        self.weights = dict(weights)
        for spec in self.tasks:
            for term in ("cls", "reg") if not spec.perception else ():
                self.weights.setdefault(f"{spec.name}/{term}", self.weight(f"plan/{term}"))
        self.register_buffer("box_reg_w", torch.tensor(BOX_REG_WEIGHTS), persistent=False)
        self.register_buffer("box_cost_w", torch.tensor(BOX_COST_WEIGHTS), persistent=False)

    def forward(self, blocks: list[dict], batch: dict, priors: dict[str, torch.Tensor]) -> dict:
        """priors: task -> metric anchors (N, ...) (planning: winner-takes-all by anchor)."""
        terms: dict[str, torch.Tensor] = {}
        for out in blocks:
            parts = {}
            for spec in self.tasks:
                if spec.name in out:  # the separate layout's decoders each output some of the tasks
                    parts.update(spec.loss(self, spec.name, out, batch, priors[spec.name]))
            for k, v in parts.items():
                terms[k] = terms.get(k, 0.0) + self.weight(k) * v
        terms["loss"] = sum(terms.values())
        return terms

    def weight(self, term: str) -> float:
        if term not in self.weights:
            raise ValueError(f"UniTeDCriterion: loss_weights has no {term!r} (given: {sorted(self.weights)})")
        return self.weights[term]

    # ---------------------------------------------------------------- detection + motion
    def match_agents(self, pred: dict, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Hungarian per sample on focal class cost x 2 + weighted L1 box cost x 0.25 -> (b, pred_idx, gt_idx)."""
        gt10 = encode_box(batch["gt_boxes"], batch["gt_velocity"])[..., :10]
        idx = []
        for b in range(gt10.shape[0]):
            g = batch["gt_agent_mask"][b].nonzero().squeeze(1)
            with torch.no_grad():
                cost = 2.0 * focal_cost(pred["logits"][b], batch["gt_labels"][b, g]) + 0.25 * torch.cdist(
                    pred["anchor"][b, :, :10] * self.box_cost_w, gt10[b, g] * self.box_cost_w, p=1
                )
            rows, cols = hungarian(cost, "agent")
            idx.append((torch.full_like(rows, b), rows, g[cols.to(g.device)].cpu()))
        b, rows, cols = (torch.cat(x).to(gt10.device) for x in zip(*idx))
        return b, rows, cols

    def detection_and_motion(self, name: str, out: dict, batch: dict, prior=None) -> dict:
        """The box task's terms and, on its matched queries, the motion terms."""
        agent, motion = out[name], out["motion"]
        b, rows, cols = self.match_agents(agent, batch)
        num_pos = max(len(b), 1)
        target_cls = torch.zeros_like(agent["logits"])
        target_cls[b, rows, batch["gt_labels"][b, cols]] = 1.0
        box = agent["anchor"][b, rows]  # (P, 11)
        gt = encode_box(batch["gt_boxes"][b, cols], batch["gt_velocity"][b, cols])  # (P, 11)
        quality = agent["quality"][b, rows]  # (P, 2)
        cns_target = torch.exp(-(box[:, :3] - gt[:, :3]).norm(dim=-1)).detach()
        yaw_cos = F.cosine_similarity(box[:, [SIN_YAW, COS_YAW]], gt[:, [SIN_YAW, COS_YAW]], dim=-1)
        return {
            "det/cls": sigmoid_focal_loss(agent["logits"], target_cls) / num_pos,
            "det/box": ((box[:, :10] - gt[:, :10]).abs() * self.box_reg_w).sum() / num_pos,
            "det/cns": F.binary_cross_entropy_with_logits(quality[:, 0], cns_target, reduction="sum") / num_pos,
            "det/yns": gaussian_focal_loss(quality[:, 1], (yaw_cos > 0).float().detach()) / num_pos,
            **self.motion(motion, batch, b, rows, cols),
        }

    def motion(self, motion: dict, batch: dict, b, rows, cols) -> dict:
        """Best mode by masked average displacement on matched agents; focal on mode logits + L1 on that mode."""
        trajs = motion["trajs"][b, rows]  # (P, M, 12, 2)
        gt = batch["gt_agent_future"][b, cols]  # (P, 12, 2)
        mask = batch["gt_agent_future_mask"][b, cols].float()  # (P, 12)
        has_future = mask.sum(-1) > 0
        ade = ((trajs - gt[:, None]).norm(dim=-1) * mask[:, None]).sum(-1) / mask.sum(-1, keepdim=True).clamp(min=1)
        best = ade.argmin(dim=1)  # (P,)
        n = max(int(has_future.sum()), 1)
        logits = motion["logits"][b, rows][has_future]
        target = one_hot_like(logits, torch.arange(len(logits), device=logits.device), best[has_future])
        l1 = (trajs[torch.arange(len(best)), best] - gt).abs().sum(-1) * mask  # (P, 12)
        return {
            "motion/cls": sigmoid_focal_loss(logits, target) / n,
            "motion/reg": (l1.sum(-1) / mask.sum(-1).clamp(min=1)).sum() / n,
        }

    # ---------------------------------------------------------------- map
    def map(self, name: str, out: dict, batch: dict, prior=None) -> dict:
        """Hungarian on focal cost x 1 + normalised point L1 x 10 (min over GT orders); same terms as loss."""
        pred = out[name]
        pts = self.normalizer.encode(pred["anchor"], self.spaces[name])  # (B, Nm, 20, 2)
        gt_pts = self.normalizer.encode(batch["gt_map_points"], self.spaces[name])
        target_cls = torch.zeros_like(pred["logits"])
        l1, num_pos = pts.new_zeros(()), 0
        for b in range(pts.shape[0]):
            g = batch["gt_map_mask"][b].nonzero().squeeze(1)
            labels = batch["gt_map_labels"][b, g]
            orders, valid = map_permutations(gt_pts[b, g], labels)
            dist, order = min_order_l1(pts[b], orders, valid)  # (Nm, G)
            rows, cols = hungarian(1.0 * focal_cost(pred["logits"][b], labels) + 10.0 * dist, "map")
            rows, cols = rows.to(pts.device), cols.to(pts.device)
            target_cls[b, rows, labels[cols]] = 1.0
            l1 = l1 + dist[rows, cols].sum()
            num_pos += len(rows)
        num_pos = max(num_pos, 1)
        return {"map/cls": sigmoid_focal_loss(pred["logits"], target_cls) / num_pos, "map/pts": l1 / num_pos}

    # ---------------------------------------------------------------- planning
    def trajectory(self, name: str, out: dict, batch: dict, prior: torch.Tensor) -> dict:
        """A trajectory group: its P anchor points against the first P poses of the planned future."""
        P = prior.shape[1]
        return self.planning(name, out[name], prior, batch["gt_plan"][:, :P, :2], batch["gt_plan_mask"][:, :P])

    def path(self, name: str, out: dict, batch: dict, prior: torch.Tensor) -> dict:
        return self.planning(name, out[name], prior, batch["gt_path"], batch["gt_path_mask"])

    def planning(self, group: str, pred: dict, prior: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> dict:
        """Winner-takes-all by anchor: the prior nearest the GT is the positive; L1 (metres) on its prediction."""
        if gt.shape[1] != prior.shape[1]:
            raise ValueError(
                f"planning group {group!r}: anchors have {prior.shape[1]} points, its target has {gt.shape[1]}"
            )
        B = gt.shape[0]
        best = nearest_anchor(prior.expand(B, -1, -1, -1), gt, mask)  # (B,)
        ok = mask.any(dim=1)
        n = max(int(ok.sum()), 1)
        logits = pred["logits"][..., 0][ok]  # (B', Np)
        target_cls = one_hot_like(logits, torch.arange(len(logits), device=logits.device), best[ok])
        chosen = pred["anchor"][torch.arange(B, device=gt.device), best]  # (B, P, 2)
        m = mask.float()
        l1 = ((chosen - gt).abs().sum(-1) * m).sum(-1) / m.sum(-1).clamp(min=1)
        return {f"{group}/cls": sigmoid_focal_loss(logits, target_cls) / n, f"{group}/reg": l1[ok].sum() / n}
