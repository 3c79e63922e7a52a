"""NAVSIM / OpenScene loader: ``navsim_logs/<split>/<log>.pkl`` + ``sensor_blobs/<split>/<log>/CAM_*/*.jpg``.

Scenes follow NAVSIM's ``SceneFilter``: windows of 4 history + 10 future frames, frame_interval 1, the window
dropped when its frame 3 has no route (empty ``roadblock_ids``), token = frame 3's token. We expose **one scene
per official window** with ``num_frames = 4 + future_frames``: the ClipDataset (windows i in [n_hist,
num_frames - n_future)) with n_hist = 3 and n_future = future_frames (default 8, 4 s) then evaluates exactly the
official token. ``load_frame`` serves all 14 window frames, and every future target is computed from the whole
log. One window per scene also resets streaming memory per sample, which is what NAVSIM allows (4 input frames).

Conventions, as navsim reads the OpenScene pickle (navsim/common/dataclasses.py, navsim_scenario_utils.py; writer:
OpenScene DriveEngine/process_data/create_openscene_metadata.py):

* Poses are SE(2): ``(x, y) = ego2global_translation[:2]``, heading = ``Quaternion(ego2global_rotation)
  .yaw_pitch_roll[0]`` (pyquaternion's formula, ``quaternion_yaw``); ``ego2global`` is that planar pose (at the
  logged height). Ego future, agent futures and
  the map are moved between frames with it (``convert_absolute_to_relative_se2_array``; boxes go to the world by
  ``gt_boxes_oriented_box``: rotate by the ego heading, add the ego x, y).
* ``anns.gt_boxes`` = ego-frame x, y, z, length, width, height, heading; the writer stores the heading as
  ``box yaw - ego yaw`` unwrapped, we wrap it. ``gt_velocity_3d[:2]`` = ego-frame vx, vy (navsim rotates them by
  the ego heading only). ``ego_dynamic_state`` = rear-axle vx, vy, ax, ay in the ego frame. ``timestamp`` in us.
  ``traffic_lights`` = (lane connector id, is red). ``map_location`` 'las_vegas' is 'us-nv-las-vegas-strip'
  (``NavSimScenario``).
* "lidar" in ``sensor2lidar_*`` is the ego (rear-axle) frame (nuPlan camera extrinsics are relative to the ego;
  navsim issue #71), so ``sensor2lidar`` is used as ``cam2ego``; ``distortion`` is not applied (navsim neither).

Logs are read with ``SafeUnpickler`` (numpy arrays and builtins only).
"""

from __future__ import annotations

import functools
import math
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from united.data.geometry import pose_matrix, quaternion_yaw, transform_points, wrap_angle
from united.data.nuplan_map import NuplanMap, find_gpkg
from united.data.schema import AGENT_CLASSES, EGO_FUTURE_STEPS, Agents, Cameras, Command, EgoState, Frame, MapData
from united.data.sources import (
    DEFAULT_BEV_RANGE,
    DataError,
    ImageReader,
    SkipCounter,
    SkippingSource,
    TrackFrame,
    agent_futures,
    ego_future,
    jpeg_hw,
    load_pickle,
    require,
    rigid,
    stable_track_id,
    warn_once,
    window_starts,
)

CAMERAS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
NUM_HISTORY, NUM_FUTURE, FRAME_INTERVAL = 4, 10, 1
# nuPlan tracked-object names -> AGENT_CLASSES. czone_sign and generic_object are static road-side obstacles;
# "barrier" is the nearest nuScenes class (PDM also treats all four static kinds alike).
CLASS_MAP = {
    "vehicle": "car",
    "pedestrian": "pedestrian",
    "bicycle": "bicycle",
    "traffic_cone": "traffic_cone",
    "barrier": "barrier",
    "czone_sign": "barrier",
    "generic_object": "barrier",
}
FRAME_KEYS = (
    "token",
    "timestamp",
    "log_name",
    "map_location",
    "roadblock_ids",
    "traffic_lights",
    "cams",
    "ego2global_translation",
    "ego2global_rotation",
    "ego_dynamic_state",
    "driving_command",
)
CAM_KEYS = ("data_path", "sensor2lidar_rotation", "sensor2lidar_translation", "cam_intrinsic")
ANN_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "track_tokens")
MAP_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}  # NavSimScenario.__init__
PDM_INPUTS = ("drivable_area", "lane", "lane_connector", "intersection", "route centreline", "red_light")


@dataclass(frozen=True)
class _Window:
    log: str
    start: int  # index in the log of window frame 0


def read_token_list(path: str | os.PathLike) -> set[str]:
    """Tokens of an official split: a NAVSIM scene_filter YAML (``tokens:`` list) or one token per line."""
    text = Path(path).read_text()
    if str(path).endswith((".yaml", ".yml")):
        tokens = (yaml.safe_load(text) or {}).get("tokens")
        if tokens is None:
            raise DataError(f"{path}: scene filter YAML has no 'tokens' list")
        return set(map(str, tokens))
    return {t.strip() for t in text.splitlines() if t.strip()}


class NavsimSource(SkippingSource):
    """FrameSource over OpenScene logs; ``split_logs`` maps our split names to NAVSIM data splits
    (folders under navsim_logs/), ``split_tokens`` optionally to official token-list files. Images are served at
    ``image_hw`` (None: as stored, 1080x1920) with intrinsics to match, ``image_cache`` of them kept per process and
    decoded on ``decode_device`` (see ``sources.ImageReader``)."""

    name = "navsim"

    def __init__(
        self,
        root: str,
        split_logs: dict[str, str] | None = None,
        split_tokens: dict[str, str] | None = None,
        maps_root: str | None = None,
        bev_range=DEFAULT_BEV_RANGE,
        skip_bad_frames: bool = False,
        has_route: bool = True,
        future_frames: int = 8,
        image_hw: tuple[int, int] | None = None,
        image_cache: int = 32,
        decode_device: str = "cpu",
    ):
        if not 0 <= future_frames <= NUM_FUTURE:
            raise ValueError(f"NavsimSource: option future_frames must be in [0, {NUM_FUTURE}], got {future_frames}")
        self.root = Path(root)
        self.split_logs = dict(split_logs or {"train": "trainval", "val": "trainval", "test": "test"})
        self.split_tokens = dict(split_tokens or {})
        self.maps_root = maps_root or os.environ.get("NUPLAN_MAPS_ROOT")
        self.bev_range = tuple(bev_range)
        self.has_route, self.future_frames = has_route, future_frames
        self.skips = SkipCounter(self.name, skip_bad_frames)
        self.images = ImageReader(image_hw, image_cache, decode_device)
        self._windows: dict[str, _Window] = {}
        self._log_split: dict[str, str] = {}
        self._maps: dict[str, NuplanMap] = {}

    # ------------------------------------------------------------ FrameSource
    def scenes(self, split: str) -> list[str]:
        if split not in self.split_logs:
            raise DataError(f"NavsimSource: unknown split '{split}' (option split_logs has {sorted(self.split_logs)})")
        data_split = self.split_logs[split]
        log_dir = self.root / "navsim_logs" / data_split
        if not log_dir.is_dir():
            raise DataError(f"{log_dir}: NAVSIM log folder not found (option root / split_logs['{split}'])")
        allowed = read_token_list(self.split_tokens[split]) if split in self.split_tokens else None
        out = []
        for pkl in sorted(log_dir.glob("*.pkl")):
            self._log_split[pkl.stem] = data_split
            try:
                windows = self._log_windows(pkl.stem)
            except DataError as e:  # unreadable log: skipped only under skip_bad_frames
                self.skips.handle(e)
                continue
            for w in windows:
                token = self._frames(pkl.stem)[w.start + NUM_HISTORY - 1]["token"]
                if allowed is None or token in allowed:
                    scene = f"{w.log}@{token}"
                    self._windows[scene] = w
                    out.append(scene)
        return out

    def num_frames(self, scene: str) -> int:
        return NUM_HISTORY + self.future_frames

    def load_frame(self, scene: str, index: int, with_images: bool = True) -> Frame:
        w = self._window(scene)
        if not 0 <= index < NUM_HISTORY + NUM_FUTURE:
            raise IndexError(f"{scene}: frame index {index} outside the window [0, {NUM_HISTORY + NUM_FUTURE})")
        frames = self._frames(w.log)
        i = w.start + index
        f = frames[i]
        ego2globals = self._poses(w.log)
        future = ego_future(ego2globals, i)
        ego = EgoState(
            ego2globals[i],
            np.asarray(f["ego_dynamic_state"][:2], np.float32),
            np.asarray(f["ego_dynamic_state"][2:4], np.float32),
            _command(f, self._log_path(w.log)),
        )
        frame = Frame(
            token=str(f["token"]),
            scene=scene,
            index=index,
            timestamp=float(f["timestamp"]) * 1e-6,
            cameras=self._cameras(f, w.log, with_images),
            ego=ego,
            agents=self._agents(frames, ego2globals, i, w.log),
            map=self._map(f, ego2globals[i], f"{self._log_path(w.log)} frame {i}"),
            ego_future=future,
        )
        return frame.validate(source=str(self._log_path(w.log)))

    # ------------------------------------------------------------ indexing
    def _log_windows(self, log: str) -> list[_Window]:
        frames = self._frames(log)
        bad = {i for i, f in enumerate(frames) if not self._frame_ok(f, i, log)}
        out = []
        for s in window_starts(len(frames), NUM_HISTORY + NUM_FUTURE, FRAME_INTERVAL):
            if bad & set(range(s, s + NUM_HISTORY + NUM_FUTURE)):
                continue
            if self.has_route and not len(frames[s + NUM_HISTORY - 1]["roadblock_ids"]):
                continue
            out.append(_Window(log, s))
        return out

    def _frame_ok(self, f: dict, i: int, log: str) -> bool:
        try:
            check_frame(f, f"{self._log_path(log)} frame {i}", self.root / "sensor_blobs" / self._log_split[log])
        except DataError as e:
            self.skips.handle(e)
            return False
        return True

    def _window(self, scene: str) -> _Window:
        if scene not in self._windows:
            raise KeyError(f"NavsimSource: unknown scene '{scene}' (call scenes(split) first)")
        return self._windows[scene]

    def _log_path(self, log: str) -> Path:
        return self.root / "navsim_logs" / self._log_split[log] / f"{log}.pkl"

    @functools.lru_cache(maxsize=32)  # a real log is a few MB; windows of one log are usually read together
    def _frames(self, log: str) -> list[dict]:
        frames = load_pickle(self._log_path(log))
        if not isinstance(frames, list):
            raise DataError(f"{self._log_path(log)}: a NAVSIM log must be a list of frame dicts, got {type(frames)}")
        return frames

    @functools.lru_cache(maxsize=32)
    def _poses(self, log: str) -> np.ndarray:
        """(N, 4, 4) SE(2) rear-axle ego2global of every frame of the log (navsim's ``StateSE2`` ego pose)."""
        return np.stack(
            [
                pose_matrix(
                    *np.asarray(f["ego2global_translation"], np.float64)[:2],
                    quaternion_yaw(f["ego2global_rotation"]),
                    float(f["ego2global_translation"][2]),
                )
                for f in self._frames(log)
            ]
        )

    # ------------------------------------------------------------ frame parts
    def _cameras(self, f: dict, log: str, with_images: bool) -> Cameras:
        blobs = self.root / "sensor_blobs" / self._log_split[log]
        cams = [f["cams"][c] for c in CAMERAS]
        paths = tuple(str(blobs / c["data_path"]) for c in cams)
        stored = jpeg_hw(paths[0])
        images = self.images.read(paths, tuple(f"cams.{n}.data_path" for n in CAMERAS), stored) if with_images else None
        return Cameras(
            names=CAMERAS,
            intrinsics=self.images.intrinsics(np.stack([c["cam_intrinsic"] for c in cams]), stored),
            cam2ego=np.stack([rigid(c["sensor2lidar_rotation"], c["sensor2lidar_translation"]) for c in cams]).astype(
                np.float32
            ),
            image_size=self.images.size(stored),
            images=images,
            image_paths=paths,
        )

    def _agents(self, frames: list[dict], ego2globals: np.ndarray, i: int, log: str) -> Agents:
        boxes, vel, labels, tids = _annotations(frames[i], f"{self._log_path(log)} frame {i}")
        if not len(boxes):
            return Agents.empty()
        later = []
        for k in range(i + 1, min(len(frames), i + 1 + 12)):
            b, _, _, t = _annotations(frames[k], f"{self._log_path(log)} frame {k}")
            later.append(TrackFrame(t, transform_points(b[:, :2], ego2globals[k]) if len(b) else b[:, :2]))
        fut, valid = agent_futures(tids, later, np.linalg.inv(ego2globals[i]))
        return Agents(boxes.astype(np.float32), vel.astype(np.float32), labels, tids, fut, valid)

    def _map(self, f: dict, ego2global: np.ndarray, where: str) -> MapData:
        if not self.maps_root:
            warn_once(
                "navsim-no-map",
                "NAVSIM: NUPLAN_MAPS_ROOT / maps_root not set: map task disabled and PDM "
                f"inputs missing ({', '.join(PDM_INPUTS)})",
            )
            return MapData(available=False)
        loc = MAP_ALIASES.get(str(f["map_location"]), str(f["map_location"]))
        if loc not in self._maps:
            self._maps[loc] = NuplanMap(find_gpkg(Path(self.maps_root), loc))
        red = [int(lc) for lc, is_red in f["traffic_lights"] if bool(is_red)]
        return self._maps[loc].query(ego2global, list(f["roadblock_ids"]), red, self.bev_range, where)


def check_frame(f: dict, where: str, blobs: Path) -> None:
    """Raise DataError (file, frame, field) for missing keys, cameras or files, unknown class names."""
    if not isinstance(f, dict):
        raise DataError(f"{where}: frame is a {type(f).__name__}, expected a dict")
    require(f, FRAME_KEYS, where)
    for cam in CAMERAS:
        if cam not in f["cams"]:
            raise DataError(f"{where}: missing field 'cams.{cam}'")
        require(f["cams"][cam], CAM_KEYS, f"{where} cams.{cam}")
        if not (blobs / f["cams"][cam]["data_path"]).is_file():
            raise DataError(
                f"{where}: field 'cams.{cam}.data_path' points to a missing file {blobs / f['cams'][cam]['data_path']}"
            )
    if np.asarray(f["driving_command"]).shape != (4,):
        raise DataError(f"{where}: field 'driving_command' must be a 4-way one-hot")
    if "anns" in f:
        _annotations(f, where)


def _annotations(f: dict, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (N, 7), velocities (N, 2), labels (N,), track ids (N,) of one frame (empty for the test split)."""
    anns = f.get("anns")
    if anns is None:
        return np.zeros((0, 7)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    require(anns, ANN_KEYS, f"{where} anns")
    names = [str(n) for n in anns["gt_names"]]
    unknown = [n for n in names if n not in CLASS_MAP]
    if unknown:
        raise DataError(f"{where}: field 'anns.gt_names' has unknown class name '{unknown[0]}'")
    boxes = np.asarray(anns["gt_boxes"], np.float64).reshape(-1, 7).copy()
    boxes[:, 6] = wrap_angle(boxes[:, 6])  # the writer stores box yaw - ego yaw, unwrapped
    labels = np.asarray([AGENT_CLASSES.index(CLASS_MAP[n]) for n in names], np.int64)
    tids = np.asarray([stable_track_id(str(t)) for t in anns["track_tokens"]], np.int64)
    vel = np.asarray(anns["gt_velocity_3d"], np.float64).reshape(-1, 3)[:, :2]
    if not (len(boxes) == len(labels) == len(tids) == len(vel)):
        raise DataError(f"{where}: fields 'anns.*' have different lengths")
    return boxes, np.nan_to_num(vel), labels, tids


def _command(f: dict, where) -> Command:
    onehot = np.asarray(f["driving_command"])
    if onehot.sum() != 1:
        raise DataError(f"{where}: field 'driving_command' is not one-hot: {onehot.tolist()}")
    return Command(int(np.argmax(onehot)))


# ---------------------------------------------------------------- leaderboard submission

# Where navsim's submission pickle records its trajectory classes (pickle stores a class by module and name).
TRAJECTORY_CLASS = ("navsim.common.dataclasses", "Trajectory")
SAMPLING_CLASS = ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling")
# navsim's submission layouts: v1.1 run_create_submission_pickle.py and main's two-stage one (NAVSIM v2)
PREDICTION_KEYS = {"v1": ("predictions",), "v2": ("first_stage_predictions", "second_stage_predictions")}
NAVSIM_INTERVAL = 0.5  # s between poses (navsim.common.dataclasses.NAVSIM_INTERVAL_LENGTH)


@dataclass
class TrajectorySampling:
    """Stand-in of nuPlan's ``TrajectorySampling`` (same fields; two of the three given, the third deduced)."""

    num_poses: int | None = None
    time_horizon: float | None = None
    interval_length: float | None = None

    def __post_init__(self) -> None:
        n, horizon, dt = self.num_poses, self.time_horizon, self.interval_length
        if sum(v is not None for v in (n, horizon, dt)) < 2:
            raise ValueError(f"TrajectorySampling needs two of num_poses, time_horizon, interval_length, got {self}")
        horizon = float(horizon) if horizon is not None else n * float(dt)
        dt = float(dt) if dt is not None else horizon / n
        n = n if n is not None else round(horizon / dt)
        if not math.isclose(n, horizon / dt, abs_tol=1e-10):
            raise ValueError(f"TrajectorySampling: time_horizon {horizon} is not num_poses {n} x interval {dt}")
        self.num_poses, self.time_horizon, self.interval_length = n, horizon, dt


@dataclass
class Trajectory:
    """Stand-in of navsim's ``Trajectory``: (num_poses, 3) x, y, heading in the current rear-axle frame."""

    poses: np.ndarray
    trajectory_sampling: TrajectorySampling = field(
        default_factory=lambda: TrajectorySampling(time_horizon=4, interval_length=NAVSIM_INTERVAL)
    )

    def __post_init__(self) -> None:
        if self.poses.shape != (self.trajectory_sampling.num_poses, 3):
            raise ValueError(
                f"Trajectory: poses of shape {self.poses.shape}, its sampling has "
                f"{self.trajectory_sampling.num_poses} poses of (x, y, heading)"
            )


STANDINS = {Trajectory: TRAJECTORY_CLASS, TrajectorySampling: SAMPLING_CLASS}


def trajectory_classes() -> tuple[type, type]:
    """(Trajectory, TrajectorySampling): navsim's and nuPlan's own where installed, else the stand-ins above."""
    try:
        from navsim.common.dataclasses import Trajectory as trajectory
        from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling as sampling
    except ImportError:
        return Trajectory, TrajectorySampling
    return trajectory, sampling


class _SubmissionPickler(pickle._Pickler):
    """Writes the stand-ins under navsim's / nuPlan's module paths (the standard pickler refuses a class it cannot
    import there), so the file unpickles into navsim's own classes; any other object pickles as usual."""

    def save_global(self, obj, name=None):
        if obj not in STANDINS:
            return super().save_global(obj, name)
        module, qualname = STANDINS[obj]
        self.save(module)
        self.save(qualname)
        self.write(pickle.STACK_GLOBAL)
        self.memoize(obj)


def navsim_trajectories(trajectories: dict[str, np.ndarray], stage: str = "submission") -> dict:
    """token -> navsim ``Trajectory`` of 8 poses at 0.5 s; ValueError naming the token of a bad one."""
    trajectory, sampling = trajectory_classes()
    out = {}
    for token, traj in trajectories.items():
        traj = np.asarray(traj, np.float32)
        if traj.shape != (EGO_FUTURE_STEPS, 3) or not np.isfinite(traj).all():
            raise ValueError(f"{stage} token {token}: trajectory must be finite (8, 3), got {traj.shape}")
        out[str(token)] = trajectory(traj, sampling(num_poses=EGO_FUTURE_STEPS, interval_length=NAVSIM_INTERVAL))
    return out


def write_navsim_submission(
    path: str | os.PathLike,
    trajectories: dict[str, np.ndarray],
    version: str = "v1",
    second_stage: dict[str, np.ndarray] | None = None,
    team_name: str = "united",
    authors: list[str] | None = None,
    email: str = "",
    institution: str = "",
    country: str = "",
) -> None:
    """NAVSIM leaderboard pickle as navsim's ``run_create_submission_pickle`` writes it: its metadata keys and
    ``predictions = [{token: Trajectory}]`` (v1), or the first and second stage predictions of NAVSIM v2's
    two-stage splits, the second stage over their synthetic scenes (``second_stage``, required for v2). The
    trajectories are navsim's ``Trajectory`` objects with nuPlan's ``TrajectorySampling`` (4 s at 0.5 s); without
    navsim installed the stand-ins are recorded under navsim's class paths, so the file needs navsim to be read."""
    if version not in PREDICTION_KEYS:
        raise ValueError(f"submission version must be one of {sorted(PREDICTION_KEYS)}, got {version!r}")
    stages = [trajectories] if version == "v1" else [trajectories, second_stage]
    if stages[-1] is None:
        raise ValueError(
            "a NAVSIM v2 submission needs second_stage: the trajectories on the synthetic scenes of "
            "the two-stage split, which NavsimSource does not serve; create it with navsim's "
            "run_create_submission_pickle.py and united.agents.navsim.UniTeDAgent (data/README.md)"
        )
    payload = {
        "team_name": team_name,
        "authors": authors or [],
        "email": email,
        "institution": institution,
        "country / region": country,
    }
    payload.update({key: [navsim_trajectories(preds, key)] for key, preds in zip(PREDICTION_KEYS[version], stages)})
    with open(path, "wb") as fh:
        _SubmissionPickler(fh, protocol=4).dump(payload)
