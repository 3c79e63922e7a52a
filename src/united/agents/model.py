"""A checkpoint as a streaming planner agent (``united.agents.PlannerAgent``) over schema Frames: one frame in, one
plan out, the model's memory carried from frame to frame (``UniTeD.predict``). The PDM evaluation, the closed loop,
the NAVSIM agent and the CARLA agent all call it, so the batch they build is the one ``ClipDataset`` builds for
evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from united.closedloop.controller import Plan
from united.data.schema import (
    EGO_FUTURE_STEPS,
    PATH_POINTS,
    SPEED_STEPS,
    Agents,
    Cameras,
    EgoFuture,
    EgoState,
    Frame,
    MapData,
)
from united.data.transforms import normalize_images, resize_images, resized_ego2img


def sensor_frame(token: str, scene: str, index: int, timestamp: float, cameras: Cameras, ego: EgoState) -> Frame:
    """A Frame of what a benchmark's agent is given (sensors and ego state, no labels), checked field by field."""
    nothing = EgoFuture(
        np.zeros((EGO_FUTURE_STEPS, 3), np.float32),
        np.zeros(EGO_FUTURE_STEPS, bool),
        np.zeros((PATH_POINTS, 2), np.float32),
        np.zeros(PATH_POINTS, bool),
        np.zeros(SPEED_STEPS, np.float32),
        np.zeros(SPEED_STEPS, bool),
    )
    frame = Frame(token, scene, index, timestamp, cameras, ego, Agents.empty(), MapData(available=False), nothing)
    return frame.validate(source=scene)


def frame_batch(frame: Frame, image_hw: tuple[int, int], scene_start: bool) -> dict:
    """The inputs of the batch contract (``united.data.batch``) for one current frame and no history (T = 1)."""
    if frame.cameras.images is None:
        raise ValueError(f"frame {frame.token}: the model needs camera images (cameras.images is None)")
    hw = tuple(image_hw)
    img = normalize_images(resize_images(frame.cameras.images, hw))
    ego = frame.ego
    status = np.concatenate([ego.velocity, ego.acceleration]).astype(np.float32)
    return {
        "img": torch.from_numpy(img)[None, None],
        "ego2img": torch.from_numpy(resized_ego2img(frame.cameras, hw))[None, None],
        "ego2global": torch.from_numpy(np.asarray(ego.ego2global, np.float64))[None, None],
        "timestamp": torch.tensor([[frame.timestamp]], dtype=torch.float64),
        "command": torch.tensor([int(ego.command)], dtype=torch.int64),
        "ego_status": torch.from_numpy(status)[None],
        "scene_start": torch.tensor([scene_start]),
        "image_hw": hw,
        "token": [frame.token],
        "scene": [frame.scene],
    }


class ModelPlanner:
    """``plan(frame) -> Plan`` of a trained system (``united.load_checkpoint``); ``reset()`` starts a new stream and
    re-seeds its diffusion noise with ``seed``, so that a stream (a route) plans the same whatever ran before it
    (``seed=None``: the noise comes from torch's global generator, as in a Lightning evaluation pass).
    ``diffusion_start``: ``UniTeD.predict``'s ``start``, "noisy" (the paper's inference) or "clean"."""

    name, needs_images = "UniTeD", True

    def __init__(
        self, system: torch.nn.Module, cfg, device: str = "cpu", diffusion_start: str = "noisy", seed: int | None = 0
    ) -> None:
        self.net = system.net.to(device).eval()
        self.diffusion_start, self.seed = diffusion_start, seed
        self.device = torch.device(device)
        self.image_hw = tuple(cfg.data.image_hw)
        self.cfg = cfg
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> ModelPlanner:
        from united.utils.checkpoint import load_checkpoint

        system, cfg = load_checkpoint(path, map_location=device)
        return cls(system, cfg, device)

    @property
    def decoupled(self) -> bool:
        """The Bench2Drive flavour: a path and a speed profile besides the trajectory."""
        return "path" in self.net.plan_tasks

    def reset(self) -> None:
        self.memory, self.start, self.outputs = None, True, None
        self.generator = None if self.seed is None else torch.Generator(self.device).manual_seed(self.seed)

    @torch.no_grad()
    def plan(self, frame: Frame) -> Plan:
        batch = frame_batch(frame, self.image_hw, self.start)
        batch = {k: v.to(self.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        pred = self.net.predict(batch, memory=self.memory, start=self.diffusion_start, generator=self.generator)
        self.memory, self.start = pred["memory"], False
        self.outputs = pred["plan"]  # every candidate and its score, for closed-loop diagnosis
        out = {k: v[0].double().cpu().numpy() for k, v in pred["plan"].items() if k in ("traj", "path", "speed")}
        return Plan(out["traj"], out.get("path"), out.get("speed"))
