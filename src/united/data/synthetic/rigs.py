"""Pinhole camera rig presets (a registry: add a rig with ``register_rig``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from united.data.schema import Cameras


@dataclass(frozen=True)
class CameraSpec:
    name: str
    yaw_deg: float  # optical axis heading in the ego frame (0 = forward, 90 = left)
    hfov_deg: float
    position: tuple[float, float, float]  # ego frame (rear axle origin), metres


def _ring(
    names_yaws: list[tuple[str, float, float]], centre: float = 1.6, radius: float = 0.6, height: float = 1.8
) -> tuple[CameraSpec, ...]:
    """Roof-mounted cameras on a small circle above the cabin, looking outwards (level, no roll)."""
    return tuple(
        CameraSpec(n, yaw, fov, (centre + radius * np.cos(np.radians(yaw)), radius * np.sin(np.radians(yaw)), height))
        for n, yaw, fov in names_yaws
    )


RIGS: dict[str, tuple[CameraSpec, ...]] = {}


def register_rig(name: str, cameras: tuple[CameraSpec, ...]) -> None:
    RIGS[name] = cameras


# NAVSIM / nuPlan order CAM_F0, L0..L2, R0..R2, B0; headings chosen to tile 360 deg (paper silent).
register_rig(
    "navsim8",
    _ring(
        [
            ("CAM_F0", 0, 70),
            ("CAM_L0", 50, 70),
            ("CAM_L1", 100, 70),
            ("CAM_L2", 145, 70),
            ("CAM_R0", -50, 70),
            ("CAM_R1", -100, 70),
            ("CAM_R2", -145, 70),
            ("CAM_B0", 180, 70),
        ]
    ),
)
# nuScenes order and headings; the back camera is wider, as on the real car.
register_rig(
    "nuscenes6",
    _ring(
        [
            ("CAM_FRONT", 0, 70),
            ("CAM_FRONT_LEFT", 55, 70),
            ("CAM_FRONT_RIGHT", -55, 70),
            ("CAM_BACK_LEFT", 110, 70),
            ("CAM_BACK_RIGHT", -110, 70),
            ("CAM_BACK", 180, 110),
        ]
    ),
)


def rig_cameras(rig: str, image_size: tuple[int, int]) -> Cameras:
    """Cameras (no images) of a preset for images of ``image_size`` = (H, W)."""
    if rig not in RIGS:
        raise ValueError(f"unknown camera rig '{rig}'; available: {sorted(RIGS)}")
    h, w = image_size
    specs = RIGS[rig]
    intr = np.zeros((len(specs), 3, 3), np.float32)
    cam2ego = np.zeros((len(specs), 4, 4), np.float32)
    for v, spec in enumerate(specs):
        f = w / (2 * np.tan(np.radians(spec.hfov_deg) / 2))
        intr[v] = [[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]]
        yaw = np.radians(spec.yaw_deg)
        forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        cam2ego[v, :3, :3] = np.stack([right, down, forward], 1)  # columns: OpenCV x, y, z axes in the ego frame
        cam2ego[v, :3, 3] = spec.position
        cam2ego[v, 3, 3] = 1.0
    return Cameras(tuple(s.name for s in specs), intr, cam2ego, (h, w))
