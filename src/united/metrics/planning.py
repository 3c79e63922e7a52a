"""Open-loop planning L2 and collision rate (UniAD per-step and VAD/SparseDrive cumulative-average conventions).

``l2_at_Xs`` / ``collision_at_Xs``: the value at the step of X s (UniAD). ``l2_avg_Xs`` / ``collision_avg_Xs``: the
mean of the per-step values over 0.5 .. X s (VAD); ``l2_avg`` / ``collision_avg``: their mean over 1, 2, 3 s.
Collision: the ego box (L 4.084, W 1.85, centre 0.5 m ahead of the planned point, UniAD) against the GT agents at
the same future step; a step counts only when the GT ego trajectory itself does not collide. Samples whose GT
is incomplete over the 6 steps are skipped. Agents keep their current size and yaw along their future (our choice:
the batch has future centres only).
"""

from __future__ import annotations

import numpy as np
from shapely import Polygon, STRtree

from united.data.geometry import box_polygon_xy

EGO_LENGTH, EGO_WIDTH, EGO_FORWARD_OFFSET = 4.084, 1.85, 0.5
STEPS = 6  # 0.5 .. 3.0 s
SECONDS = {1: 1, 2: 3, 3: 5}  # step index of 1 / 2 / 3 s


def _yaw(traj: np.ndarray) -> np.ndarray:
    """(T,) headings: the given yaw, or the direction of travel from the origin for (T, 2) trajectories."""
    if traj.shape[-1] >= 3:
        return traj[:, 2]
    d = np.diff(np.concatenate([np.zeros((1, 2)), traj[:, :2]]), axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def ego_boxes(traj: np.ndarray) -> np.ndarray:
    """(T, 7) ego boxes along a (T, 2|3) trajectory, shifted forward by the UniAD offset."""
    yaw = _yaw(traj)
    out = np.zeros((len(traj), 7))
    out[:, :2] = traj[:, :2] + EGO_FORWARD_OFFSET * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    out[:, 3:6] = [EGO_LENGTH, EGO_WIDTH, 1.0]
    out[:, 6] = yaw
    return out


def collides(
    traj: np.ndarray, agent_boxes: np.ndarray, agent_future: np.ndarray, agent_valid: np.ndarray
) -> np.ndarray:
    """(T,) bool: ego box at step t intersects an agent box at its step-t centre (agent_future (Na, T', 2))."""
    ego = [Polygon(p) for p in box_polygon_xy(ego_boxes(traj))]
    hit = np.zeros(len(traj), bool)
    for t in range(len(traj)):
        keep = agent_valid[:, t]
        if not keep.any():
            continue
        boxes = agent_boxes[keep].copy()
        boxes[:, :2] = agent_future[keep, t]
        tree = STRtree([Polygon(p) for p in box_polygon_xy(boxes)])
        hit[t] = len(tree.query(ego[t], predicate="intersects")) > 0
    return hit


def planning_errors(
    pred: np.ndarray,
    gt: np.ndarray,
    gt_mask: np.ndarray,
    agent_boxes: np.ndarray,
    agent_future: np.ndarray,
    agent_future_mask: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-step L2 (6,) and collision flags (6,) of one sample, or None when its GT is incomplete."""
    if pred.shape[0] < STEPS or gt.shape[0] < STEPS:
        raise ValueError(f"planning_errors: need >= {STEPS} steps, got pred {pred.shape} gt {gt.shape}")
    if not gt_mask[:STEPS].all():
        return None
    pred, gt = pred[:STEPS], gt[:STEPS]
    l2 = np.linalg.norm(pred[:, :2] - gt[:, :2], axis=-1)
    valid = agent_future_mask[:, :STEPS].astype(bool)
    gt_hit = collides(gt, agent_boxes, agent_future[:, :STEPS], valid)
    pred_hit = collides(pred, agent_boxes, agent_future[:, :STEPS], valid)
    return l2, pred_hit & ~gt_hit


def summarise(l2: np.ndarray, collision: np.ndarray) -> dict[str, float]:
    """Both conventions from (S, 6) per-sample per-step L2 and collision flags of the evaluated samples."""
    step_l2, step_col = l2.mean(0), collision.astype(float).mean(0)  # (6,)
    out = {}
    for sec, k in SECONDS.items():
        out[f"l2_at_{sec}s"], out[f"collision_at_{sec}s"] = float(step_l2[k]), float(step_col[k])
        out[f"l2_avg_{sec}s"], out[f"collision_avg_{sec}s"] = (
            float(step_l2[: k + 1].mean()),
            float(step_col[: k + 1].mean()),
        )
    out["l2_avg"] = float(np.mean([out[f"l2_avg_{s}s"] for s in SECONDS]))
    out["collision_avg"] = float(np.mean([out[f"collision_avg_{s}s"] for s in SECONDS]))
    return out
