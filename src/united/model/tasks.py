"""The tasks UniTeD denoises jointly, one `TaskSpec` each: the decoder, the model, the losses, the memory and the
anchors tool loop over these specs and hold no task names of their own.

A task is a set of anchor queries: agent boxes and map polylines (perception), and the planning groups: "plan"
(NAVSIM's 8 x 0.5 s trajectory), or Bench2Drive's decoupled "path" (20 x 1 m) and "traj" (6 x 0.5 s) (paper,
"Unified Anchor Representation"; the Bench2Drive groups as SparseDrive-style path / speed planning).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from united.data.geometry import resample_polyline
from united.data.schema import AGENT_CLASSES, EGO_FUTURE_STEPS, FRAME_DT, MAP_CLASSES, SPEED_STEPS, Frame
from united.data.targets import MAP_POINTS
from united.model.heads import DetectionHead, PointSetHead
from united.model.keypoints import BoxKeypoints, PolylineKeypoints
from united.model.losses import UniTeDCriterion
from united.model.normalize import AGENT_DIM, decode_box

ROLES = ("perception", "planning")
AGENT_RANGE_M = 55.0  # agent anchors cluster the boxes within this BEV distance (SparseDrive)
MAX_KEYPOINT_OFFSET_M = 2.0  # learned polyline keypoint offsets stay within this distance of their point


@dataclass(frozen=True)
class TaskSpec:
    """One task of the joint query set.

    name: the key of its anchors, queries, head outputs, memory slots and anchor files.
    role: "perception" | "planning": the paradigm switch (diffusion / regression) it follows, and its decoder in
        the separate layout.
    anchor_shape: one anchor's shape; None stands for the points of the anchor file (any count).
    space: the AnchorNormalizer range it is diffused in.
    ars_key: the key of its threshold tau in conf/ars.
    box: anchors are SparseDrive's 11-d boxes (keypoints from the decoded box, moved in memory with their
        velocity and k-means over centres with mean sizes) rather than (P, 2) point sets.
    keypoints: (dim, points, decoder options) -> its keypoint generator of the spatial attention.
    head: (dim, points) -> its refinement head of every block.
    loss: UniTeDCriterion method (criterion, name, block outputs, batch, metric anchor prior) -> loss terms.
    anchor_gt: a frame's ground truth that the anchors tool clusters: (n, *shape) rows.
    outputs: (name, last block's outputs) -> its entries of `UniTeD.predict`'s result (a planning task: of "plan").
    motion: its queries also predict multi-modal motion (SparseDrive's motion head on the detection queries).
    """

    name: str
    role: str
    anchor_shape: tuple[int | None, ...]
    space: str
    ars_key: str
    keypoints: Callable[..., nn.Module]
    head: Callable[[int, int], nn.Module]
    loss: Callable[..., dict]
    anchor_gt: Callable[[Frame], np.ndarray]
    outputs: Callable[[str, dict], dict]
    box: bool = False
    motion: bool = False

    def __post_init__(self):
        if self.role not in ROLES:
            raise ValueError(f"TaskSpec {self.name!r}: role={self.role!r}; choose one of {ROLES}")
        if self.outputs is None:
            raise ValueError(f"TaskSpec {self.name!r}: a task needs `outputs` (its prediction entries)")

    @property
    def perception(self) -> bool:
        return self.role == "perception"

    def flat_dim(self, points: int) -> int:
        """Coordinates of one anchor of `points` points (None in `anchor_shape`), flattened."""
        return math.prod(points if d is None else d for d in self.anchor_shape)


# ---------------------------------------------------------------- keypoints and heads (decoder options by name)
def make_box_keypoints(dim: int, points: int, *, num_learnable_pts: int, **_) -> nn.Module:
    return BoxKeypoints(dim, num_learnable_pts)


def make_map_keypoints(dim: int, points: int, *, map_offsets: int, map_heights, **_) -> nn.Module:
    return PolylineKeypoints(dim, points, map_offsets, map_heights, MAX_KEYPOINT_OFFSET_M)


def make_waypoint_keypoints(dim: int, points: int, *, plan_heights, **_) -> nn.Module:
    return PolylineKeypoints(dim, points, 0, plan_heights, MAX_KEYPOINT_OFFSET_M)


def make_detection_head(dim: int, points: int) -> nn.Module:
    return DetectionHead(dim, len(AGENT_CLASSES))


def make_map_head(dim: int, points: int) -> nn.Module:
    return PointSetHead(dim, len(MAP_CLASSES), points)


def make_score_head(dim: int, points: int) -> nn.Module:
    return PointSetHead(dim, 1, points)  # one logit: the candidate's score


# ---------------------------------------------------------------- prediction entries
def box_outputs(name: str, last: dict) -> dict:
    """ "det": boxes (B, N, 7), velocity (B, N, 2), best class score and label; "motion": its modes."""
    boxes, velocity = decode_box(last[name]["anchor"])
    p = last[name]["logits"].sigmoid()
    return {
        "det": {"boxes": boxes, "velocity": velocity, "scores": p.amax(-1), "labels": p.argmax(-1)},
        "motion": {"trajs": last["motion"]["trajs"], "mode_scores": last["motion"]["logits"].sigmoid()},
    }


def polyline_outputs(name: str, last: dict) -> dict:
    """ "map": points (B, N, P, 2), best class score and label."""
    p = last[name]["logits"].sigmoid()
    return {"map": {"points": last[name]["anchor"], "scores": p.amax(-1), "labels": p.argmax(-1)}}


def yaw_from_waypoints(points: torch.Tensor) -> torch.Tensor:
    """(..., P, 2) waypoints from the ego origin -> (..., P, 3) x, y, yaw: the tangent at each waypoint, i.e. the
    mean of its two adjacent unit chords (exact on a circular arc; the last waypoint uses its own chord). Where the
    trajectory does not move, the previous yaw is kept (0, the ego heading, before the first move)."""
    q = torch.cat([torch.zeros_like(points[..., :1, :]), points], dim=-2)  # (..., P + 1, 2)
    chord = q[..., 1:, :] - q[..., :-1, :]  # (..., P, 2) k-1 -> k
    unit = chord / chord.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    tangent = unit + torch.cat([unit[..., 1:, :], unit[..., -1:, :]], dim=-2)  # (..., P, 2)
    moving = tangent.norm(dim=-1) > 1e-6
    yaw = torch.atan2(tangent[..., 1], tangent[..., 0])
    index = torch.arange(1, yaw.shape[-1] + 1, device=yaw.device)
    last_moving = torch.where(moving, index, 0).cummax(dim=-1).values  # 0: not moved yet
    yaw = torch.cat([torch.zeros_like(yaw[..., :1]), yaw], dim=-1).gather(-1, last_moving)
    return torch.cat([points, yaw.unsqueeze(-1)], dim=-1)


def best_candidate(name: str, last: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A planning group's candidates (B, N, P, 2), their scores (B, N) and the highest-scoring one (B, P, 2)."""
    cand, score = last[name]["anchor"], last[name]["logits"][..., 0].sigmoid()
    return cand, score, cand[torch.arange(cand.shape[0]), score.argmax(dim=1)]


def trajectory_outputs(name: str, last: dict) -> dict:
    """ "traj": the selected trajectory (B, P, 3) with the yaw of its waypoint direction; its "candidates" and
    "scores"."""
    cand, score, best = best_candidate(name, last)
    return {"traj": yaw_from_waypoints(best), "candidates": cand, "scores": score}


def trajectory_speed_outputs(name: str, last: dict) -> dict:
    """The trajectory entries and "speed" (B, P): the selected waypoints' spacing per FRAME_DT, Bench2Drive's
    speed profile (SparseDrive-style path / speed planning)."""
    out = trajectory_outputs(name, last)
    xy = out["traj"][..., :2]
    prev = torch.cat([torch.zeros_like(xy[:, :1]), xy[:, :-1]], dim=1)
    return {**out, "speed": (xy - prev).norm(dim=-1) / FRAME_DT}


def path_outputs(name: str, last: dict) -> dict:
    """ "path": the selected path (B, P, 2); its "path_candidates" and "path_scores"."""
    cand, score, best = best_candidate(name, last)
    return {"path": best, "path_candidates": cand, "path_scores": score}


# ---------------------------------------------------------------- what the anchors tool clusters
def box_gt(f: Frame) -> np.ndarray:
    """(n, 6) centres x, y, z and log w, l, h of the boxes within AGENT_RANGE_M."""
    b = f.agents.boxes
    near = b[np.hypot(b[:, 0], b[:, 1]) < AGENT_RANGE_M]
    return np.concatenate([near[:, :3], np.log(np.maximum(near[:, [4, 3, 5]], 1e-3))], axis=1).reshape(-1, 6)


def polyline_gt(f: Frame) -> np.ndarray:
    """(n, MAP_POINTS, 2) map polylines resampled as the map targets are, in driving order as stored."""
    lines = [resample_polyline(line, MAP_POINTS) for line in f.map.lines if len(line) > 1]
    return np.asarray(lines, np.float64).reshape(-1, MAP_POINTS, 2)


def future_gt(poses: int) -> Callable[[Frame], np.ndarray]:
    """(0 or 1, poses, 2): the first `poses` future ego positions when all of them are valid."""

    def gt(f: Frame) -> np.ndarray:
        fut = f.ego_future
        if len(fut.valid) < poses or not fut.valid[:poses].all():
            return np.zeros((0, poses, 2))
        return np.asarray(fut.poses[None, :poses, :2], np.float64)

    return gt


def path_gt(f: Frame) -> np.ndarray:
    """(0 or 1, P, 2): the ego path (20 points at 1 m) when fully valid."""
    fut = f.ego_future
    path = np.asarray(fut.path, np.float64).reshape(1, -1, 2)
    return path if fut.path_valid.all() else path[:0]


# ---------------------------------------------------------------- the tasks
def _planning(name: str, space: str, loss, anchor_gt, outputs) -> TaskSpec:
    """A planning group: scored waypoint candidates, refreshed with the planning threshold."""
    return TaskSpec(
        name,
        role="planning",
        anchor_shape=(None, 2),
        space=space,
        ars_key="planning",
        keypoints=make_waypoint_keypoints,
        head=make_score_head,
        loss=loss,
        anchor_gt=anchor_gt,
        outputs=outputs,
    )


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            "agent",
            role="perception",
            anchor_shape=(AGENT_DIM,),
            space="agent",
            ars_key="detection",
            keypoints=make_box_keypoints,
            head=make_detection_head,
            loss=UniTeDCriterion.detection_and_motion,
            anchor_gt=box_gt,
            outputs=box_outputs,
            box=True,
            motion=True,
        ),
        TaskSpec(
            "map",
            role="perception",
            anchor_shape=(None, 2),
            space="map",
            ars_key="map",
            keypoints=make_map_keypoints,
            head=make_map_head,
            loss=UniTeDCriterion.map,
            anchor_gt=polyline_gt,
            outputs=polyline_outputs,
        ),
        # 8 x 0.5 s (NAVSIM)
        _planning("plan", "plan", UniTeDCriterion.trajectory, future_gt(EGO_FUTURE_STEPS), trajectory_outputs),
        _planning("path", "path", UniTeDCriterion.path, path_gt, path_outputs),  # 20 points x 1 m (Bench2Drive)
        # the first 6 poses, 3 s: the horizon of Bench2Drive's speed profile
        _planning("traj", "plan", UniTeDCriterion.trajectory, future_gt(SPEED_STEPS), trajectory_speed_outputs),
    )
}
# planning flavour -> its planning tasks (the perception tasks are shared by every flavour); their `outputs` together
# form `predict`'s "plan" entries
FLAVOURS = {"trajectory": ("plan",), "path_speed": ("path", "traj")}
PERCEPTION = tuple(name for name, spec in TASKS.items() if spec.perception)


def task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; the tasks are {sorted(TASKS)} (united.model.tasks.TASKS)")
    return TASKS[name]


def flavour_tasks(flavour: str) -> tuple[TaskSpec, ...]:
    """The specs of a planning flavour's model: the perception tasks, then its planning groups."""
    if flavour not in FLAVOURS:
        raise ValueError(f"planning_flavour={flavour!r}; choose one of {sorted(FLAVOURS)}")
    return tuple(task(name) for name in PERCEPTION + FLAVOURS[flavour])
