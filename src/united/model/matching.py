"""Target assignment: Hungarian matching for detection and map (with MapTR point-order equivalence) and
nearest-anchor winner-takes-all for planning and motion modes."""

from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment

from united.data.schema import MAP_CLASSES
from united.utils.checks import NonFiniteLossError

CLOSED_MAP_CLASSES = (MAP_CLASSES.index("ped_crossing"),)  # polygons: any start point, either direction


def hungarian(cost: torch.Tensor, task: str = "matching") -> tuple[torch.Tensor, torch.Tensor]:
    """cost (N, G) -> (pred_idx, gt_idx) of the minimum-cost one-to-one assignment (scipy). Non-finite costs
    (predictions of a diverged run) raise the loss guard's error naming ``task``, before scipy refuses them."""
    bad = ~torch.isfinite(cost)
    if bad.any():
        raise NonFiniteLossError(
            f"task {task!r}: {int(bad.sum())} of {bad.numel()} Hungarian matching costs are NaN "
            "or inf: the predictions diverged (lower model.optimizer.lr, or check the inputs)"
        )
    rows, cols = linear_sum_assignment(cost.detach().cpu().numpy())
    return torch.as_tensor(rows, dtype=torch.long), torch.as_tensor(cols, dtype=torch.long)


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Sigmoid focal classification cost (Deformable-DETR / SparseDrive): logits (N, K), labels (G,) -> (N, G)."""
    p = logits.sigmoid()[:, labels]
    pos = -alpha * (1 - p) ** gamma * (p + 1e-8).log()
    neg = -(1 - alpha) * p**gamma * (1 - p + 1e-8).log()
    return pos - neg


def _order_table(num_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Point orders per element kind: 0 open line (2 orders), 1 closed ring whose last point repeats the first
    (P-1 shifts x 2 directions), 2 closed ring without the repeat (P shifts x 2). (3, O, P) indices + (3, O) valid."""
    num_orders = 2 * num_points
    idx = torch.zeros(3, num_orders, num_points, dtype=torch.long)
    valid = torch.zeros(3, num_orders, dtype=torch.bool)
    ar = torch.arange(num_points)
    idx[0, :2] = torch.stack([ar, ar.flip(0)])
    valid[0, :2] = True
    for kind, ring in ((1, num_points - 1), (2, num_points)):
        shifts = (torch.arange(ring)[:, None] + torch.arange(ring)[None]) % ring  # (ring, ring)
        if ring < num_points:  # re-close the ring
            shifts = torch.cat([shifts, shifts[:, :1]], dim=1)
        idx[kind, : 2 * ring] = torch.cat([shifts, shifts.flip(1)])
        valid[kind, : 2 * ring] = True
    return idx, valid


def map_permutations(points: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Equivalent orders of GT map elements (MapTR): points (G, P, 2), labels (G,) -> (G, O, P, 2), valid (G, O)."""
    idx, valid = _order_table(points.shape[1])
    idx, valid = idx.to(points.device), valid.to(points.device)
    closed = torch.isin(labels, torch.as_tensor(CLOSED_MAP_CLASSES, device=labels.device))
    repeats_first = (points[:, 0] - points[:, -1]).norm(dim=-1) < 1e-3
    kind = torch.where(closed, torch.where(repeats_first, 1, 2), 0)  # (G,)
    order = idx[kind]  # (G, O, P)
    permuted = torch.gather(
        points[:, None].expand(-1, order.shape[1], -1, -1), 2, order[..., None].expand(-1, -1, -1, 2)
    )
    return permuted, valid[kind]


def min_order_l1(pred: torch.Tensor, gt_orders: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean L1 between every prediction and every GT, minimised over GT orders.
    pred (N, P, 2), gt_orders (G, O, P, 2), valid (G, O) -> cost (N, G), best order (N, G)."""
    diff = (pred[:, None, None] - gt_orders[None]).abs().mean(dim=(-1, -2))  # (N, G, O)
    diff = diff.masked_fill(~valid[None], float("inf"))
    return diff.min(dim=-1)


def nearest_anchor(anchors: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Winner-takes-all by anchor (DiffusionDrive): anchors (B, N, P, 2), gt (B, P, 2), mask (B, P) -> (B,) index of
    the anchor with the smallest masked mean L2 to the GT."""
    dist = (anchors - gt[:, None]).norm(dim=-1)  # (B, N, P)
    m = mask[:, None].float()
    return ((dist * m).sum(-1) / m.sum(-1).clamp(min=1)).argmin(dim=1)
