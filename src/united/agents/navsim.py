"""A UniTeD checkpoint as a NAVSIM agent (navsim/agents/abstract_agent.py's interface), to be scored by navsim's own
``run_pdm_score.py`` and turned into a leaderboard file by its ``run_create_submission_pickle.py``
(data/README.md says how).

navsim hands the agent an ``AgentInput``: the ego statuses of the 4 input frames (1.5 s at 2 Hz; pose x, y,
heading in the current rear-axle frame, rear-axle velocity and acceleration, the 4-way driving command) and the
cameras of the frames the agent's ``SensorConfig`` asks for (image, ``sensor2lidar`` extrinsics, intrinsics). Each
frame becomes a schema Frame with the NAVSIM loader's conventions (camera order, "lidar" = the ego frame, the
command one-hot), the history frames are streamed into the model's memory (as NAVSIM's 4 input frames allow) and
the current frame's 8 poses at 0.5 s are returned as navsim's ``Trajectory``.

Without navsim installed the module still imports: navsim's classes are used where importable, else stand-ins
with their fields (``united.data.navsim.Trajectory`` / ``TrajectorySampling``, ``SensorConfig`` below)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from united.agents.model import ModelPlanner, sensor_frame
from united.data.geometry import pose_matrix
from united.data.navsim import CAMERAS, NAVSIM_INTERVAL, NUM_HISTORY, _command, trajectory_classes
from united.data.schema import EGO_FUTURE_STEPS, Cameras, EgoState
from united.data.sources import rigid


@dataclass
class SensorConfig:
    """Stand-in of navsim's ``SensorConfig``: per sensor, True / False or the input frames (0..3) to load."""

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
        return [
            name for name, use in asdict(self).items() if use is True or (isinstance(use, list) and iteration in use)
        ]


def sensor_config_class() -> type:
    try:
        from navsim.common.dataclasses import SensorConfig as navsim_config
    except ImportError:
        return SensorConfig
    return navsim_config


def navsim_cameras(cameras, where: str) -> Cameras:
    """navsim ``Cameras`` of one frame -> schema Cameras in the loader's order, ``sensor2lidar`` as cam2ego."""
    views = []
    for name in CAMERAS:
        cam = getattr(cameras, name.lower())
        if cam.image is None or cam.intrinsics is None or cam.sensor2lidar_rotation is None:
            raise ValueError(
                f"{where}: camera {name.lower()} has no image / calibration (the agent's SensorConfig "
                "asks for every camera of the frames it streams)"
            )
        views.append(cam)
    sizes = {np.asarray(c.image).shape for c in views}
    if len(sizes) != 1 or len(next(iter(sizes))) != 3:
        raise ValueError(f"{where}: camera images must be (H, W, 3) of one size, got {sorted(sizes)}")
    images = np.stack([np.asarray(c.image, np.uint8) for c in views])
    return Cameras(
        names=CAMERAS,
        intrinsics=np.stack([c.intrinsics for c in views]).astype(np.float32),
        cam2ego=np.stack([rigid(c.sensor2lidar_rotation, c.sensor2lidar_translation) for c in views]).astype(
            np.float32
        ),
        image_size=tuple(images.shape[1:3]),
        images=images,
    )


class UniTeDAgent(torch.nn.Module):
    """navsim's agent interface around ``ModelPlanner``. ``checkpoint_path`` is loaded by ``initialize()`` (or pass
    a ``planner``); ``history_frames`` (0..3) past frames are streamed into the memory before the current one.
    navsim's scripts only call the interface's methods, so the class needs no navsim base class."""

    requires_scene = False

    def __init__(
        self,
        checkpoint_path: str | None = None,
        trajectory_sampling=None,
        device: str | None = None,
        history_frames: int = NUM_HISTORY - 1,
        planner: ModelPlanner | None = None,
    ) -> None:
        super().__init__()
        _, sampling = trajectory_classes()
        self._trajectory_sampling = trajectory_sampling or sampling(
            num_poses=EGO_FUTURE_STEPS, interval_length=NAVSIM_INTERVAL
        )
        if (self._trajectory_sampling.num_poses, self._trajectory_sampling.interval_length) != (
            EGO_FUTURE_STEPS,
            NAVSIM_INTERVAL,
        ):
            raise ValueError(
                f"UniTeDAgent plans {EGO_FUTURE_STEPS} poses at {NAVSIM_INTERVAL} s; option "
                f"trajectory_sampling asks for {self._trajectory_sampling}"
            )
        if not 0 <= history_frames < NUM_HISTORY:
            raise ValueError(
                f"UniTeDAgent: option history_frames must be in [0, {NUM_HISTORY - 1}], got {history_frames}"
            )
        if (checkpoint_path is None) == (planner is None):
            raise ValueError("UniTeDAgent needs exactly one of checkpoint_path or planner")
        self.checkpoint_path, self.history_frames, self.planner = checkpoint_path, history_frames, planner
        self.device_name = device or ("cuda" if torch.cuda.is_available() else "cpu")

    def name(self) -> str:
        return "UniTeD"

    def initialize(self) -> None:
        if self.planner is None:
            self.planner = ModelPlanner.from_checkpoint(self.checkpoint_path, self.device_name)
        if self.planner.decoupled:
            raise ValueError(
                f"{self.checkpoint_path or 'planner'}: a Bench2Drive-flavour checkpoint (path + speed); "
                "NAVSIM needs the trajectory flavour (8 poses at 0.5 s)"
            )

    def get_sensor_config(self):
        """Every camera at the streamed input frames (the last ``history_frames + 1`` of 4), no lidar."""
        frames = list(range(NUM_HISTORY - 1 - self.history_frames, NUM_HISTORY))
        return sensor_config_class()(**{name.lower(): frames for name in CAMERAS}, lidar_pc=False)

    def frames(self, agent_input) -> list:
        """Schema Frames of the streamed input frames; poses in the current frame, 0.5 s apart."""
        n = len(agent_input.ego_statuses)
        if n < self.history_frames + 1 or len(agent_input.cameras) != n:
            raise ValueError(
                f"AgentInput: {n} ego statuses and {len(agent_input.cameras)} camera frames; the agent "
                f"streams {self.history_frames + 1}"
            )
        out = []
        for i in range(n - 1 - self.history_frames, n):
            status, where = agent_input.ego_statuses[i], f"AgentInput frame {i}"
            x, y, heading = np.asarray(status.ego_pose, np.float64)
            ego = EgoState(
                pose_matrix(x, y, heading),
                np.asarray(status.ego_velocity, np.float32)[:2],
                np.asarray(status.ego_acceleration, np.float32)[:2],
                _command({"driving_command": status.driving_command}, where),
            )
            out.append(
                sensor_frame(
                    f"input-{i}",
                    "navsim-agent-input",
                    i,
                    (i - n + 1) * NAVSIM_INTERVAL,
                    navsim_cameras(agent_input.cameras[i], where),
                    ego,
                )
            )
        return out

    def compute_trajectory(self, agent_input):
        if self.planner is None:
            self.initialize()
        self.planner.reset()
        for frame in self.frames(agent_input):
            plan = self.planner.plan(frame)
        trajectory, _ = trajectory_classes()
        return trajectory(plan.trajectory.astype(np.float32), self._trajectory_sampling)
