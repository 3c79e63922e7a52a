"""A UniTeD checkpoint as a CARLA leaderboard agent for Bench2Drive: the leaderboard's ``AutonomousAgent`` interface
(leaderboard/leaderboard/autoagents/autonomous_agent.py), loaded by ``leaderboard_evaluator.py --agent
<this file> --agent-config <checkpoint>`` through ``get_entry_point`` (data/README.md says how).

Sensors are Bench2DriveZoo's UniAD / VAD agents' (team_code/vad_b2d_agent.py ``sensors``): the six cameras at the
mounts and resolution of Bench2Drive's collector (tools/data_collect.py), an IMU, a GNSS and the speedometer. Every
0.5 s of game time (the model's frame rate; the leaderboard ticks at 20 Hz) the images, the ego pose and the
route command become a schema Frame, read as the Bench2Drive loader reads the collector's files (CARLA's
left-handed axes flipped by ``united.data.bench2drive``, images through the collector's JPEG quality, the anno's
speed and IMU acceleration as ego state, the RoadOption as command), and the model plans with its memory carried
over the route; at every tick ``united.drive``'s controller (Bench2DriveZoo's PID) follows the latest plan.

Pose: the leaderboard's SENSORS track gives no ground-truth pose. As the Zoo's agents do, the GNSS fix is turned
into CARLA's metric frame (the map's geo reference solved from the first route point, whose position and fix the
leaderboard gives) and the compass gives the heading; unlike them, the fix is moved 1.4 m forward from the GNSS
mount to the vehicle origin, the pose the model was trained with. The route command and the controller's steering
target are the Zoo's ``RoutePlanner(4.0, 50.0)`` (team_code/planner.py) on the leaderboard's GNSS route.

Without CARLA / the leaderboard installed the module still imports: the base class and ``carla.VehicleControl``
are then stand-ins (``AutonomousAgent`` below and ``united.closedloop.controller.VehicleControl``)."""

from __future__ import annotations

import math
from enum import Enum

import cv2
import numpy as np
import torch
from scipy.optimize import brentq

from united.agents.model import ModelPlanner, sensor_frame
from united.closedloop.controller import PlanFollower, VehicleControl
from united.closedloop.route_planner import RoutePlanner
from united.data.bench2drive import CAMERAS, ROAD_OPTION, camera_to_ego, carla_yaw
from united.data.geometry import pose_matrix
from united.data.schema import FRAME_DT, Cameras, EgoState

try:  # the leaderboard imports carla itself
    import carla
    from leaderboard.autoagents.autonomous_agent import AutonomousAgent, Track
except ImportError:
    carla = None

    class Track(Enum):
        SENSORS = "SENSORS"

    class AutonomousAgent:
        """Stand-in of the leaderboard's base class: what the evaluator sets before ``setup``."""

        def __init__(self, carla_host: str = "localhost", carla_port: int = 2000, debug: bool = False) -> None:
            self.track = Track.SENSORS
            self._global_plan = self._global_plan_world_coord = None

        def set_global_plan(self, global_plan_gps, global_plan_world_coord) -> None:
            """The route as (GNSS dict {lat, lon, z}, RoadOption) and (carla.Transform, RoadOption) pairs (the
            leaderboard's base class first thins them to points 50 m apart)."""
            self._global_plan, self._global_plan_world_coord = global_plan_gps, global_plan_world_coord


IMAGE_W, IMAGE_H = 1600, 900
# tools/data_collect.py rig: name -> x, y, z (m, CARLA ego axes), roll, pitch, yaw (degrees), fov (degrees)
CAMERA_RIG = {
    "CAM_FRONT": (0.80, 0.0, 1.60, 0.0, 0.0, 0.0, 70),
    "CAM_FRONT_LEFT": (0.27, -0.55, 1.60, 0.0, 0.0, -55.0, 70),
    "CAM_FRONT_RIGHT": (0.27, 0.55, 1.60, 0.0, 0.0, 55.0, 70),
    "CAM_BACK": (-2.0, 0.0, 1.60, 0.0, 0.0, 180.0, 110),
    "CAM_BACK_LEFT": (-0.32, -0.55, 1.60, 0.0, 0.0, -110.0, 70),
    "CAM_BACK_RIGHT": (-0.32, 0.55, 1.60, 0.0, 0.0, 110.0, 70),
}
GNSS_X = -1.4  # m: the GNSS / IMU mount behind the vehicle origin
JPEG_QUALITY = 20  # the collector saves its camera images at this quality (Env_Manager.save)
EARTH_RADIUS_EQUA = 6378137.0  # m, CARLA's geo conversion


def sensor_specs() -> list[dict]:
    """The Zoo agents' sensor suite: six cameras, IMU, GNSS and speedometer (their debug BEV camera left out)."""
    cams = [
        {
            "type": "sensor.camera.rgb",
            "x": x,
            "y": y,
            "z": z,
            "roll": roll,
            "pitch": pitch,
            "yaw": yaw,
            "width": IMAGE_W,
            "height": IMAGE_H,
            "fov": fov,
            "id": name,
        }
        for name, (x, y, z, roll, pitch, yaw, fov) in CAMERA_RIG.items()
    ]
    mount = {"x": GNSS_X, "y": 0.0, "z": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0}
    return cams + [
        {"type": "sensor.other.imu", **mount, "sensor_tick": 0.05, "id": "IMU"},
        {"type": "sensor.other.gnss", **mount, "sensor_tick": 0.01, "id": "GPS"},
        {"type": "sensor.speedometer", "reading_frequency": 20, "id": "SPEED"},
    ]


def carla_matrix(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(4, 4) of a CARLA transform in its left-handed axes, angles in degrees (carla.Transform.get_matrix; the
    collector's tools/utils.py ``get_matrix``)."""
    cy, sy, cr, sr, cp, sp = (f(math.radians(a)) for a in (yaw, roll, pitch) for f in (math.cos, math.sin))
    return np.array(
        [
            [cp * cy, cy * sp * sr - sy * cr, -cy * sp * cr - sy * sr, x],
            [sy * cp, sy * sp * sr + cy * cr, -sy * sp * cr + cy * sr, y],
            [sp, -cp * sr, cp * cr, z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def intrinsic(fov: float, width: int = IMAGE_W, height: int = IMAGE_H) -> np.ndarray:
    """Pinhole K of a CARLA camera (tools/utils.py ``build_projection_matrix``)."""
    focal = width / (2.0 * math.tan(math.radians(fov) / 2))
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def rig_cameras(images: np.ndarray | None = None) -> Cameras:
    """The six cameras in the loader's order, calibrated as the collector's anno ``sensors`` record them."""
    rig = [CAMERA_RIG[name] for name in CAMERAS]
    return Cameras(
        names=CAMERAS,
        intrinsics=np.stack([intrinsic(r[6]) for r in rig]).astype(np.float32),
        cam2ego=np.stack([camera_to_ego(carla_matrix(*r[:6])) for r in rig]).astype(np.float32),
        image_size=(IMAGE_H, IMAGE_W),
        images=images,
    )


def camera_image(bgra: np.ndarray, sensor: str) -> np.ndarray:
    """(H, W, 3) RGB of a CARLA camera's BGRA frame after the collector's JPEG round trip (the training images)."""
    if bgra.shape != (IMAGE_H, IMAGE_W, 4) or bgra.dtype != np.uint8:
        raise ValueError(
            f"sensor {sensor}: expected a ({IMAGE_H}, {IMAGE_W}, 4) uint8 BGRA image, got {bgra.shape} {bgra.dtype}"
        )
    _, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(bgra[..., :3]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def mercator_y(lat: float) -> float:
    return math.log(math.tan((90.0 + lat) * math.pi / 360.0))


def gps_to_location(lat: float, lon: float, lat_ref: float, lon_ref: float) -> np.ndarray:
    """CARLA world (x, y) of a GNSS fix: the inverse of CARLA's Mercator geo conversion (the Zoo's
    ``gps_to_location``)."""
    scale = math.cos(math.radians(lat_ref))
    x = scale * EARTH_RADIUS_EQUA * math.pi * (lon - lon_ref) / 180.0
    y = scale * EARTH_RADIUS_EQUA * (mercator_y(lat_ref) - mercator_y(lat))
    return np.array([x, y])


def geo_reference(location_xy, lat: float, lon: float) -> tuple[float, float]:
    """The map's (lat_ref, lon_ref) from one point's CARLA position and GNSS fix (the Zoo agents' ``_init``)."""
    x, y = (float(v) for v in location_xy)
    # y depends on lat_ref only, increasing within a degree of the fix (a degree is 111 km, a town a few km)
    lat_ref = brentq(lambda ref: gps_to_location(lat, lon, ref, lon)[1] - y, lat - 1.0, lat + 1.0, xtol=1e-13)
    lon_ref = lon - 180.0 * x / (math.cos(math.radians(lat_ref)) * EARTH_RADIUS_EQUA * math.pi)
    return lat_ref, lon_ref


def vehicle_control(control: VehicleControl):
    """``carla.VehicleControl`` of the controller's output (the stand-in itself without CARLA)."""
    if carla is None:
        return control
    return carla.VehicleControl(throttle=control.throttle, steer=control.steer, brake=control.brake)


def get_entry_point() -> str:
    return "UniTeDCarlaAgent"


class UniTeDCarlaAgent(AutonomousAgent):
    """``setup(path_to_conf_file)``: the checkpoint path (Bench2Drive's evaluator appends ``+<save name>``)."""

    def setup(self, path_to_conf_file: str) -> None:
        self.track = Track.SENSORS
        checkpoint, _, name = str(path_to_conf_file).partition("+")
        self.route_name = name or "route"
        self.planner = ModelPlanner.from_checkpoint(checkpoint, "cuda" if torch.cuda.is_available() else "cpu")
        if self.planner.net.num_views != len(CAMERAS):
            raise ValueError(
                f"{checkpoint}: the model reads {self.planner.net.num_views} cameras, the Bench2Drive rig "
                f"has {len(CAMERAS)} ({', '.join(CAMERAS)})"
            )
        self.follower, self.route, self.next_plan, self.step = PlanFollower(), None, -math.inf, 0

    def sensors(self) -> list[dict]:
        return sensor_specs()

    def start_route(self) -> None:
        """Geo reference and route commands from the leaderboard's route; a new route starts a new memory."""
        (first, _), (fix, _) = self._global_plan_world_coord[0], self._global_plan[0]
        self.lat_ref, self.lon_ref = geo_reference((first.location.x, first.location.y), fix["lat"], fix["lon"])
        points = [gps_to_location(g["lat"], g["lon"], self.lat_ref, self.lon_ref) for g, _ in self._global_plan]
        self.route = RoutePlanner(np.stack(points), [int(getattr(o, "value", o)) for _, o in self._global_plan])
        self.planner.reset()

    def ego_state(self, input_data: dict) -> tuple[np.ndarray, EgoState, np.ndarray]:
        """(x, y, yaw) of the vehicle origin in our axes, the EgoState as the loader reads the collector's anno, and
        the route's target point (our axes)."""
        lat, lon = np.asarray(input_data["GPS"][1], np.float64)[:2]
        imu = np.asarray(input_data["IMU"][1], np.float64)
        compass, accel = (imu[-1], imu[:2]) if np.isfinite(imu[-1]) else (0.0, np.zeros(2))  # NaN in early ticks
        gnss = gps_to_location(lat, lon, self.lat_ref, self.lon_ref)
        target, option = self.route.step(gnss)
        if option not in ROAD_OPTION:
            raise ValueError(f"route RoadOption {option} is not one of CARLA's ({sorted(ROAD_OPTION)})")
        yaw = carla_yaw(math.degrees(compass) - 90.0)  # compass: 0 north (-y in CARLA), clockwise
        x, y = gnss[0] - GNSS_X * math.cos(yaw), -gnss[1] - GNSS_X * math.sin(yaw)
        speed = float(input_data["SPEED"][1]["speed"])
        ego = EgoState(
            pose_matrix(x, y, yaw),
            np.array([speed, 0.0], np.float32),
            np.array([accel[0], -accel[1]], np.float32),
            ROAD_OPTION[option],
        )
        return np.array([x, y, yaw]), ego, np.array([target[0], -target[1]])

    def run_step(self, input_data: dict, timestamp: float):
        if self.route is None:
            self.start_route()
        pose, ego, target = self.ego_state(input_data)
        if timestamp >= self.next_plan - 1e-6:
            images = np.stack([camera_image(np.asarray(input_data[name][1]), name) for name in CAMERAS])
            frame = sensor_frame(
                f"{self.route_name}/{self.step:05d}",
                self.route_name,
                self.step,
                float(timestamp),
                rig_cameras(images),
                ego,
            )
            self.follower.set_plan(self.planner.plan(frame), pose)
            self.next_plan, self.step = timestamp + FRAME_DT, self.step + 1
        return vehicle_control(self.follower.control(pose, float(ego.velocity[0]), target))

    def destroy(self) -> None:
        self.planner = None
        if torch.cuda.is_available():
            torch.cuda.empty_cache()
