"""Stand-ins of navsim's and nuPlan's classes, written from their definitions (navsim/common/dataclasses.py:
Camera, Cameras, Lidar, EgoStatus, AgentInput, Trajectory, SensorConfig, AgentInput.from_scene_dict_list;
nuplan/planning/simulation/trajectory/trajectory_sampling.py: TrajectorySampling;
navsim/planning/simulation/planner/pdm_planner/utils/pdm_geometry_utils.py:
convert_absolute_to_relative_se2_array), and ``install`` to register them under the devkits' module paths."""

from __future__ import annotations

import math
import sys
import types
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

DATACLASSES = "navsim.common.dataclasses"
SAMPLING = "nuplan.planning.simulation.trajectory.trajectory_sampling"


@dataclass
class TrajectorySampling:
    num_poses: int | None = None
    time_horizon: float | None = None
    interval_length: float | None = None

    def __post_init__(self) -> None:
        if self.time_horizon:
            self.time_horizon = float(self.time_horizon)
        if self.interval_length:
            self.interval_length = float(self.interval_length)
        if self.num_poses and self.time_horizon and not self.interval_length:
            self.interval_length = self.time_horizon / self.num_poses
        elif self.num_poses and self.interval_length and not self.time_horizon:
            self.time_horizon = self.num_poses * self.interval_length
        elif self.time_horizon and self.interval_length and not self.num_poses:
            self.num_poses = int(self.time_horizon / self.interval_length)
        elif not (self.num_poses and self.time_horizon and self.interval_length):
            raise ValueError("Cant initialize class!")

    def __hash__(self) -> int:
        return hash((self.num_poses, self.time_horizon, self.interval_length))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, TrajectorySampling)
            and other.num_poses == self.num_poses
            and math.isclose(other.time_horizon, self.time_horizon)
            and math.isclose(other.interval_length, self.interval_length)
        )


@dataclass
class Trajectory:
    poses: np.ndarray
    trajectory_sampling: TrajectorySampling = TrajectorySampling(time_horizon=4, interval_length=0.5)  # noqa: RUF009

    def __post_init__(self):
        assert self.poses.ndim == 2
        assert self.poses.shape[0] == self.trajectory_sampling.num_poses
        assert self.poses.shape[1] == 3


@dataclass
class SensorConfig:
    cam_f0: bool | list[int]
    cam_l0: bool | list[int]
    cam_l1: bool | list[int]
    cam_l2: bool | list[int]
    cam_r0: bool | list[int]
    cam_r1: bool | list[int]
    cam_r2: bool | list[int]
    cam_b0: bool | list[int]
    lidar_pc: bool | list[int]

    def get_sensors_at_iteration(self, iteration: int) -> list[str]:
        out = []
        for name, include in asdict(self).items():
            if (isinstance(include, bool) and include) or (isinstance(include, list) and iteration in include):
                out.append(name)
        return out


@dataclass
class Camera:
    image: np.ndarray | None = None
    sensor2lidar_rotation: np.ndarray | None = None
    sensor2lidar_translation: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    distortion: np.ndarray | None = None
    camera_path: Path | None = None


@dataclass
class Cameras:
    cam_f0: Camera
    cam_l0: Camera
    cam_l1: Camera
    cam_l2: Camera
    cam_r0: Camera
    cam_r1: Camera
    cam_r2: Camera
    cam_b0: Camera


@dataclass
class Lidar:
    lidar_pc: np.ndarray | None = None
    lidar_path: Path | None = None


@dataclass
class EgoStatus:
    ego_pose: np.ndarray
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray
    driving_command: np.ndarray
    in_global_frame: bool = False


@dataclass
class AgentInput:
    ego_statuses: list[EgoStatus]
    cameras: list[Cameras]
    lidars: list[Lidar]


def relative_se2(origin: np.ndarray, poses: np.ndarray) -> np.ndarray:
    theta = -origin[2]
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    rel = poses - origin[None]
    rel[..., :2] = rel[..., :2] @ rot.T
    rel[:, 2] = np.arctan2(np.sin(rel[:, 2]), np.cos(rel[:, 2]))
    return rel


def quaternion_yaw(q) -> float:
    """pyquaternion's ``Quaternion(*q).yaw_pitch_roll[0]``."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z - x * y), 1 - 2 * (y * y + z * z)))


def agent_input(frames: list[dict], sensor_blobs: Path, config: SensorConfig, num_history: int = 4) -> AgentInput:
    """``AgentInput.from_scene_dict_list``: poses relative to the last input frame, images as PIL loads them
    (RGB; read with cv2 here)."""
    poses = np.array(
        [[*f["ego2global_translation"][:2], quaternion_yaw(f["ego2global_rotation"])] for f in frames[:num_history]],
        np.float64,
    )
    local = relative_se2(poses[-1], poses)
    statuses, cameras = [], []
    for i, f in enumerate(frames[:num_history]):
        state = f["ego_dynamic_state"]
        statuses.append(
            EgoStatus(
                np.array(local[i], np.float32),
                np.array(state[:2], np.float32),
                np.array(state[2:], np.float32),
                f["driving_command"],
            )
        )
        names, cams = config.get_sensors_at_iteration(i), {}
        for key, cam in f["cams"].items():
            cams[key.lower()] = (
                Camera(
                    image=cv2.cvtColor(cv2.imread(str(sensor_blobs / cam["data_path"])), cv2.COLOR_BGR2RGB),
                    sensor2lidar_rotation=cam["sensor2lidar_rotation"],
                    sensor2lidar_translation=cam["sensor2lidar_translation"],
                    intrinsics=cam["cam_intrinsic"],
                    distortion=cam["distortion"],
                    camera_path=cam["data_path"],
                )
                if key.lower() in names
                else Camera()
            )
        cameras.append(Cameras(**cams))
    return AgentInput(statuses, cameras, [Lidar() for _ in statuses])


def install(monkeypatch) -> None:
    """Register the stand-ins as navsim / nuPlan (undone by ``monkeypatch`` at the end of the test)."""
    classes = {
        DATACLASSES: (Trajectory, SensorConfig, AgentInput, EgoStatus, Camera, Cameras, Lidar),
        SAMPLING: (TrajectorySampling,),
    }
    for path, members in classes.items():
        parts = path.split(".")
        for k in range(1, len(parts) + 1):
            name = ".".join(parts[:k])
            if name not in sys.modules:
                monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
        for cls in members:  # the module a pickle records, as for navsim's own classes
            monkeypatch.setattr(cls, "__module__", path)
            monkeypatch.setattr(sys.modules[path], cls.__name__, cls, raising=False)
