"""The one scene schema: the contract between every data source and the model.

Conventions (the only place they are written down; every loader converts into them):

* Each frame stores its geometry in **its own ego frame**: origin at the ego reference point
  (rear axle for NAVSIM/nuPlan, the vehicle origin elsewhere), x forward, y left, z up.
* Units: metres, seconds, radians, m/s, m/s^2. Yaw is counter-clockwise from +x, wrapped to [-pi, pi).
* Boxes are centred: ``(x, y, z, l, w, h, yaw)``; ``l`` along the heading, ``w`` across it.
* ``ego2global`` (4x4) maps ego-frame points of that frame into a fixed world frame; it is how
  memory and history move between frames (``relative_pose``).
* Cameras: ``intrinsics`` (V,3,3) pinhole matrices in pixels of the stored image, ``cam2ego`` (V,4,4)
  camera-to-ego extrinsics with the OpenCV camera axes (x right, y down, z forward).
  ``ego2img`` (V,4,4) = K @ inv(cam2ego) is the ego-to-pixel projection; after a resize the
  DataModule rescales K so that it stays exact.
* Time sampling: frames at 2 Hz (0.5 s). Agent futures: 12 steps x 0.5 s (6 s). Ego future: 8 poses x 0.5 s
  (4 s, NAVSIM). Ego path: 20 points every 1 m. Speed profile: 6 speeds x 0.5 s (3 s, Bench2Drive).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np

# Canonical detection classes (nuScenes' ten, so its official eval applies unchanged); every
# loader maps its own names onto these.
AGENT_CLASSES: tuple[str, ...] = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)
# Vector-map classes of the map task (MapTR order).
MAP_CLASSES: tuple[str, ...] = ("lane_divider", "ped_crossing", "road_boundary")
# Polygon layers the planning metrics use (keys of ``MapData.polygons``).
POLYGON_LAYERS: tuple[str, ...] = (
    "drivable_area",  # union of roads, intersections, car parks
    "lane",  # lane surfaces (one polygon per lane)
    "lane_connector",  # lane surfaces inside intersections
    "intersection",
    "crosswalk",
    "red_light",  # lane connectors whose light is red at this frame
    "carpark",
)

AGENT_FUTURE_STEPS = 12
EGO_FUTURE_STEPS = 8
PATH_POINTS = 20
PATH_SPACING_M = 1.0
SPEED_STEPS = 6
FRAME_DT = 0.5


class Command(IntEnum):
    """High-level driving command (NAVSIM's one-hot order is left, straight, right, unknown)."""

    LEFT = 0
    STRAIGHT = 1
    RIGHT = 2
    UNKNOWN = 3


class SchemaError(ValueError):
    """A frame or clip violates the schema; the message names the field and its source."""


@dataclass
class Cameras:
    names: tuple[str, ...]
    intrinsics: np.ndarray  # (V, 3, 3) float32, pixels of the stored image
    cam2ego: np.ndarray  # (V, 4, 4) float32
    image_size: tuple[int, int]  # (H, W) of the stored images
    images: np.ndarray | None = None  # (V, H, W, 3) uint8 RGB; None when loaded without images
    image_paths: tuple[str, ...] | None = None  # where the images live, for error messages

    @property
    def num_views(self) -> int:
        return len(self.names)

    @property
    def ego2img(self) -> np.ndarray:
        """(V, 4, 4) ego -> homogeneous pixel projection: u = P[0]@p / P[2]@p, v = P[1]@p / P[2]@p."""
        v = self.num_views
        k = np.zeros((v, 4, 4), dtype=np.float64)
        k[:, :3, :3] = self.intrinsics
        k[:, 3, 3] = 1.0
        return (k @ np.linalg.inv(self.cam2ego.astype(np.float64))).astype(np.float32)


@dataclass
class EgoState:
    ego2global: np.ndarray  # (4, 4) float64
    velocity: np.ndarray  # (2,) ego frame, m/s
    acceleration: np.ndarray  # (2,) ego frame, m/s^2
    command: Command = Command.UNKNOWN


@dataclass
class Agents:
    boxes: np.ndarray  # (N, 7) x, y, z, l, w, h, yaw in this frame's ego frame
    velocities: np.ndarray  # (N, 2) ego frame, m/s
    labels: np.ndarray  # (N,) int64 index into AGENT_CLASSES
    track_ids: np.ndarray  # (N,) int64, persistent across the frames of a scene
    future: np.ndarray  # (N, 12, 2) future centre positions in THIS frame's ego frame
    future_valid: np.ndarray  # (N, 12) bool
    attributes: np.ndarray | None = None  # (N,) int64 index into metrics.detection.ATTRIBUTES, -1 none; nuScenes

    @classmethod
    def empty(cls) -> Agents:
        return cls(
            boxes=np.zeros((0, 7), np.float32),
            velocities=np.zeros((0, 2), np.float32),
            labels=np.zeros((0,), np.int64),
            track_ids=np.zeros((0,), np.int64),
            future=np.zeros((0, AGENT_FUTURE_STEPS, 2), np.float32),
            future_valid=np.zeros((0, AGENT_FUTURE_STEPS), bool),
        )

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep: np.ndarray) -> Agents:
        return Agents(
            self.boxes[keep],
            self.velocities[keep],
            self.labels[keep],
            self.track_ids[keep],
            self.future[keep],
            self.future_valid[keep],
            None if self.attributes is None else self.attributes[keep],
        )


@dataclass
class MapData:
    """Vector map in this frame's ego frame, cropped to the configured BEV range."""

    lines: list[np.ndarray] = field(default_factory=list)  # each (P, 2); ped crossings are closed rings
    line_labels: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))  # index into MAP_CLASSES
    centerlines: list[np.ndarray] = field(default_factory=list)  # each (P, 2), in driving direction
    centerline_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    successors: dict[int, list[int]] = field(default_factory=dict)  # lane connectivity by centerline id
    polygons: dict[str, list[np.ndarray]] = field(default_factory=dict)  # POLYGON_LAYERS -> [(K, 2)]
    # (P, 3) x, y, yaw of the route centerline (NAVSIM: PDM-Closed's, whole, not cropped to the BEV range)
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    route_lane_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))  # on-route centerline ids
    # per centerline: the roadblock (nuPlan) / road (CARLA) it belongs to, -1 unknown; its speed limit, NaN unknown
    centerline_roadblock_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    centerline_speed_limits: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.float32))  # m/s
    # roadblocks of the route: navsim counts every lane of an on-route roadblock as on route
    route_roadblock_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    available: bool = True  # False when the source has no map (the map task is then disabled)
    # layer -> (K,) int64 map id of each polygon, aligned with polygons[layer] (nuPlan: the lane / lane-connector fid,
    # = its centerline id); a layer without ids is paired with centerlines by geometry (the PDM scorer's fallback)
    polygon_ids: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class EgoFuture:
    poses: np.ndarray  # (8, 3) x, y, yaw at 0.5 s .. 4 s, in this frame's ego frame
    valid: np.ndarray  # (8,) bool
    path: np.ndarray  # (20, 2) the driven path sampled every 1 m (Bench2Drive decoupled planner)
    path_valid: np.ndarray  # (20,) bool (False past the end of the log)
    speed: np.ndarray  # (6,) speed at 0.5 s .. 3 s, m/s
    speed_valid: np.ndarray  # (6,) bool


@dataclass
class Frame:
    token: str  # unique sample token
    scene: str  # scene / log id: memory resets when it changes
    index: int  # frame index inside its scene
    timestamp: float  # seconds
    cameras: Cameras
    ego: EgoState
    agents: Agents
    map: MapData
    ego_future: EgoFuture

    def validate(self, source: str = "") -> Frame:
        """Raise SchemaError naming the field (and ``source``) on shape or NaN violations."""
        where = f" in {source}" if source else ""
        v = self.cameras.num_views

        def check(name: str, arr: np.ndarray, shape: tuple) -> None:
            arr = np.asarray(arr)
            if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
                raise SchemaError(f"frame {self.token}{where}: field '{name}' has shape {arr.shape}, expected {shape}")
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                raise SchemaError(f"frame {self.token}{where}: field '{name}' contains NaN or inf")

        check("cameras.intrinsics", self.cameras.intrinsics, (v, 3, 3))
        check("cameras.cam2ego", self.cameras.cam2ego, (v, 4, 4))
        if self.cameras.images is not None:
            h, w = self.cameras.image_size
            check("cameras.images", self.cameras.images, (v, h, w, 3))
        check("ego.ego2global", self.ego.ego2global, (4, 4))
        check("ego.velocity", self.ego.velocity, (2,))
        check("ego.acceleration", self.ego.acceleration, (2,))
        n = len(self.agents)
        check("agents.boxes", self.agents.boxes, (n, 7))
        check("agents.velocities", self.agents.velocities, (n, 2))
        check("agents.labels", self.agents.labels, (n,))
        check("agents.track_ids", self.agents.track_ids, (n,))
        check("agents.future", self.agents.future, (n, AGENT_FUTURE_STEPS, 2))
        check("agents.future_valid", self.agents.future_valid, (n, AGENT_FUTURE_STEPS))
        if n and (self.agents.labels.min() < 0 or self.agents.labels.max() >= len(AGENT_CLASSES)):
            raise SchemaError(f"frame {self.token}{where}: field 'agents.labels' outside [0, {len(AGENT_CLASSES)})")
        if len(self.map.lines) != len(self.map.line_labels):
            raise SchemaError(f"frame {self.token}{where}: 'map.lines' and 'map.line_labels' differ in length")
        for i, line in enumerate(self.map.lines):
            check(f"map.lines[{i}]", line, (None, 2))
        for layer, ids in self.map.polygon_ids.items():
            if len(ids) != len(self.map.polygons.get(layer, [])):
                raise SchemaError(
                    f"frame {self.token}{where}: 'map.polygon_ids[{layer!r}]' has {len(ids)} ids for "
                    f"{len(self.map.polygons.get(layer, []))} polygons"
                )
        check("ego_future.poses", self.ego_future.poses, (EGO_FUTURE_STEPS, 3))
        check("ego_future.path", self.ego_future.path, (PATH_POINTS, 2))
        check("ego_future.speed", self.ego_future.speed, (SPEED_STEPS,))
        return self


@dataclass
class Clip:
    """``history`` frames (oldest first), the ``current`` frame, and ``future`` frames (images dropped)
    that the planning metrics need (agent tracks over the next 4 s)."""

    history: list[Frame]
    current: Frame
    future: list[Frame] = field(default_factory=list)

    @property
    def frames(self) -> list[Frame]:
        """History and current frame, oldest first: the model's input sequence."""
        return [*self.history, self.current]

    @property
    def token(self) -> str:
        return self.current.token


class FrameSource(Protocol):
    """What every dataset (synthetic, NAVSIM, nuScenes, Bench2Drive) provides to the clip dataset.

    Frames of a scene are ordered in time at the dataset's sampling rate (2 Hz)."""

    name: str

    def scenes(self, split: str) -> list[str]: ...

    def num_frames(self, scene: str) -> int: ...

    def load_frame(self, scene: str, index: int, with_images: bool = True) -> Frame: ...
