"""The batch contract between the clip DataModule and the model / systems, and the collate function.

A batch is a dict. B batch, T = n_hist + 1 frames (oldest first, current frame last), V views,
Na = max_agents, Nm = max_map. Frames other than the current one carry only the input keys.

Inputs (all T frames):
    img          (B,T,V,3,H,W) float32  ImageNet-normalised RGB (absent when loaded with_images=False)
    ego2img      (B,T,V,4,4) float32    ego frame of that frame -> pixels of the resized image,
                                        u = row0·p / row2·p, v = row1·p / row2·p (pixel centres at integers)
    image_hw     tuple (H, W)           size of ``img``
    ego2global   (B,T,4,4) float64      ego frame of that frame -> world
    timestamp    (B,T) float64          seconds
    frame_valid  (B,T) bool             the frame exists (always True for full-history windows)
Bookkeeping:
    scene_start  (B,) bool              first evaluated frame of its scene: streaming memory resets here
    token        list[str]              the current frame's sample token
    scene        list[str]              scene / log id
    sample_index (B,) long              index into the dataset (``dataset.get_clip(i)`` for the metrics)
Conditioning (current frame):
    command      (B,) long              Command: 0 left, 1 straight, 2 right, 3 unknown
    ego_status   (B,4) float32          vx, vy, ax, ay in the ego frame
Agents of the current frame inside the perception range, padded (pad: label -1, track id -1, mask False):
    gt_boxes (B,Na,7) float32 x,y,z,l,w,h,yaw | gt_velocity (B,Na,2) float32 | gt_labels (B,Na) long
    gt_track_ids (B,Na) long | gt_attributes (B,Na) long, -1 none (optional) | gt_agent_mask (B,Na) bool
    gt_agent_future (B,Na,12,2) float32     absolute future centres (0.5..6 s) in the current ego frame
    gt_agent_future_mask (B,Na,12) bool
Map of the current frame clipped to the BEV range, each element resampled to 20 points (pad label -1):
    gt_map_points (B,Nm,20,2) float32 | gt_map_labels (B,Nm) long (index into MAP_CLASSES) | gt_map_mask (B,Nm) bool
Ego (current frame):
    gt_plan (B,8,3) float32 x,y,yaw at 0.5..4 s | gt_plan_mask (B,8) bool
    gt_path (B,20,2) float32 every 1 m          | gt_path_mask (B,20) bool
    gt_speed (B,6) float32 at 0.5..3 s          | gt_speed_mask (B,6) bool
"""

from __future__ import annotations

import numpy as np
import torch

# key -> (dtype, shape symbols); the source of truth for ``check_batch``.
BATCH_SPEC: dict[str, tuple[torch.dtype, tuple[str | int, ...]]] = {
    "img": (torch.float32, ("B", "T", "V", 3, "H", "W")),
    "ego2img": (torch.float32, ("B", "T", "V", 4, 4)),
    "ego2global": (torch.float64, ("B", "T", 4, 4)),
    "timestamp": (torch.float64, ("B", "T")),
    "frame_valid": (torch.bool, ("B", "T")),
    "scene_start": (torch.bool, ("B",)),
    "sample_index": (torch.int64, ("B",)),
    "command": (torch.int64, ("B",)),
    "ego_status": (torch.float32, ("B", 4)),
    "gt_boxes": (torch.float32, ("B", "Na", 7)),
    "gt_velocity": (torch.float32, ("B", "Na", 2)),
    "gt_labels": (torch.int64, ("B", "Na")),
    "gt_track_ids": (torch.int64, ("B", "Na")),
    "gt_attributes": (torch.int64, ("B", "Na")),
    "gt_agent_mask": (torch.bool, ("B", "Na")),
    "gt_agent_future": (torch.float32, ("B", "Na", 12, 2)),
    "gt_agent_future_mask": (torch.bool, ("B", "Na", 12)),
    "gt_map_points": (torch.float32, ("B", "Nm", 20, 2)),
    "gt_map_labels": (torch.int64, ("B", "Nm")),
    "gt_map_mask": (torch.bool, ("B", "Nm")),
    "gt_plan": (torch.float32, ("B", 8, 3)),
    "gt_plan_mask": (torch.bool, ("B", 8)),
    "gt_path": (torch.float32, ("B", 20, 2)),
    "gt_path_mask": (torch.bool, ("B", 20)),
    "gt_speed": (torch.float32, ("B", 6)),
    "gt_speed_mask": (torch.bool, ("B", 6)),
}
LIST_KEYS = ("token", "scene")
OPTIONAL_KEYS = ("img", "gt_attributes")


def collate_clips(samples: list[dict]) -> dict:
    """Stack per-sample dicts of ``ClipDataset`` into a batch; string keys become lists."""
    if not samples:
        raise ValueError("collate_clips: empty list of samples")
    batch: dict = {key: [s[key] for s in samples] for key in LIST_KEYS}
    batch["image_hw"] = tuple(samples[0]["image_hw"])
    for key, (dtype, _) in BATCH_SPEC.items():
        if key in samples[0]:
            batch[key] = _stack(key, [s[key] for s in samples], dtype)
    return batch


def _stack(key: str, values: list, dtype: torch.dtype) -> torch.Tensor:
    shapes = {np.shape(v) for v in values}
    if len(shapes) > 1:
        raise ValueError(f"collate_clips: key '{key}' has different shapes across the batch: {sorted(shapes)}")
    return torch.from_numpy(np.stack([np.asarray(v) for v in values])).to(dtype)


def check_batch(batch: dict) -> dict[str, int]:
    """Check every key of the contract (dtype, shape, consistent symbols); returns the symbol sizes.
    Raises ValueError naming the key."""
    sizes: dict[str, int] = {}
    for key, (dtype, symbols) in BATCH_SPEC.items():
        if key not in batch:
            if key in OPTIONAL_KEYS:
                continue
            raise ValueError(f"batch is missing key '{key}'")
        value = batch[key]
        if not isinstance(value, torch.Tensor) or value.dtype != dtype or value.dim() != len(symbols):
            got = (value.dtype, tuple(value.shape)) if isinstance(value, torch.Tensor) else type(value).__name__
            raise ValueError(f"batch key '{key}': expected {dtype} with dims {symbols}, got {got}")
        for symbol, size in zip(symbols, value.shape):
            expected = symbol if isinstance(symbol, int) else sizes.setdefault(symbol, size)
            if size != expected:
                raise ValueError(f"batch key '{key}': size {size} for '{symbol}', expected {expected}")
    for key in LIST_KEYS:
        if len(batch.get(key, ())) != sizes["B"]:
            raise ValueError(f"batch key '{key}' must be a list of B={sizes['B']} strings")
    if "img" in batch and tuple(batch["image_hw"]) != (sizes["H"], sizes["W"]):
        raise ValueError(f"batch key 'image_hw' {batch['image_hw']} differs from img's {(sizes['H'], sizes['W'])}")
    return sizes
