"""The CARLA leaderboard agent without CARLA: its rig against Bench2DriveZoo's calibration and the loader, the GNSS
and route readings against CARLA's geo conversion and the Zoo's route planner, and a recorded drive of sensor
dictionaries as the leaderboard passes them ({id: (frame, data)}) through the tiny model and the controller."""

from __future__ import annotations

import importlib
import math
import sys
import types
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

import united.agents.carla as carla_agent
from tests.agents.tiny_model import build_planner
from tests.fixtures import b2d_fixture as fx
from united.agents.model import ModelPlanner
from united.closedloop.controller import PlanFollower, VehicleControl
from united.closedloop.route_planner import RoutePlanner
from united.data.bench2drive import CAMERAS, camera_to_ego
from united.data.schema import Command

pytestmark = pytest.mark.usefixtures("one_thread")

# Bench2DriveZoo team_code/vad_b2d_agent.py: lidar2img of two cameras at 1600 x 900 and lidar2ego, computed there
# from the collector's rig; ego axes x forward, y left (its converter's), as ours.
ZOO_LIDAR2IMG = {
    "CAM_FRONT": [
        [1.14251841e03, 8.00000000e02, 0.0, -9.52000000e02],
        [0.0, 4.50000000e02, -1.14251841e03, -8.09704417e02],
        [0.0, 1.0, 0.0, -1.19],
        [0.0, 0.0, 0.0, 1.0],
    ],
    "CAM_BACK_LEFT": [
        [-1.14251841e03, 8.00000000e02, 0.0, -6.84385123e02],
        [-4.22861679e02, -1.53909064e02, -1.14251841e03, -4.96004706e02],
        [-9.39692621e-01, -3.42020143e-01, 0.0, -4.92889531e-01],
        [0.0, 0.0, 0.0, 1.0],
    ],
}
ZOO_LIDAR2EGO = np.array([[0.0, 1, 0, -0.39], [-1, 0, 0, 0], [0, 0, 1, 1.84], [0, 0, 0, 1]])
EARTH = 6378137.0


def carla_geolocation(x: float, y: float, lat_ref: float, lon_ref: float) -> tuple[float, float]:
    """CARLA's GeoLocation::Transform (LibCarla geom/GeoLocation.cpp): Mercator at the reference's scale, +x east,
    +y south."""
    scale = math.cos(math.radians(lat_ref))
    mx = scale * math.radians(lon_ref) * EARTH + x
    my = scale * EARTH * math.log(math.tan((90.0 + lat_ref) * math.pi / 360.0)) - y
    lon = mx * 180.0 / (math.pi * EARTH * scale)
    lat = 360.0 * math.atan(math.exp(my / (EARTH * scale))) / math.pi - 90.0
    return lat, lon


def test_rig_projects_as_bench2drivezoo():
    cameras = carla_agent.rig_cameras()
    assert cameras.names == CAMERAS and cameras.image_size == (900, 1600)
    for name, lidar2img in ZOO_LIDAR2IMG.items():
        ours = cameras.ego2img[CAMERAS.index(name)].astype(np.float64) @ ZOO_LIDAR2EGO
        np.testing.assert_allclose(ours, lidar2img, atol=2e-3)


def test_rig_is_the_collectors_as_the_loader_reads_it():
    anno = fx.sensors(0)
    ours = carla_agent.rig_cameras().cam2ego
    for k, name in enumerate(CAMERAS):
        np.testing.assert_allclose(ours[k], camera_to_ego(anno[name]["cam2ego"]), atol=1e-6)
    specs = {s["id"]: s for s in carla_agent.UniTeDCarlaAgent.sensors(None)}
    assert [i for i in specs if specs[i]["type"] == "sensor.camera.rgb"] == list(CAMERAS)
    assert {(specs[i]["width"], specs[i]["height"]) for i in CAMERAS} == {(1600, 900)}
    assert {specs[i]["type"] for i in ("IMU", "GPS", "SPEED")} == {
        "sensor.other.imu",
        "sensor.other.gnss",
        "sensor.speedometer",
    }
    assert specs["GPS"]["x"] == specs["IMU"]["x"] == fx.GNSS_X


@pytest.mark.parametrize("ref", [(0.0, 0.0), (42.0, 2.0)])
def test_gnss_fix_back_to_carla_metres(ref):
    points = np.array([[120.0, -340.0], [-55.5, 12.25], [1500.0, 2200.0]])
    fixes = [carla_geolocation(*p, *ref) for p in points]
    lat_ref, lon_ref = carla_agent.geo_reference(points[0], *fixes[0])
    assert (lat_ref, lon_ref) == pytest.approx(ref, abs=1e-9)
    for p, (lat, lon) in zip(points, fixes):
        np.testing.assert_allclose(carla_agent.gps_to_location(lat, lon, lat_ref, lon_ref), p, atol=1e-6)


@dataclass
class Drive:
    """A recorded drive: the vehicle origin moves along a CARLA heading at constant speed (20 Hz ticks)."""

    origin: tuple[float, float] = (30.0, -120.0)
    yaw_deg: float = 35.0
    speed: float = 4.0
    ref: tuple[float, float] = (42.0, 2.0)

    def forward(self) -> np.ndarray:
        return np.array([math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))])

    def position(self, t: float) -> np.ndarray:
        return np.asarray(self.origin) + self.speed * t * self.forward()

    def route(self):
        # 3, 6, 12 m ahead, 2 m to one side: the route's target then lies 34 degrees off the straight plan at first
        side = 2.0 * np.array([-self.forward()[1], self.forward()[0]])
        points = [self.position(t) + side for t in (0.0, 0.75, 1.5, 3.0)]
        options = [4, 4, 1, 4]  # RoadOption LANEFOLLOW, ..., LEFT at 6 m
        gps = [
            ({"lat": lat, "lon": lon, "z": 0.0}, o)
            for (lat, lon), o in ((carla_geolocation(*p, *self.ref), o) for p, o in zip(points, options))
        ]
        world = [(SimpleNamespace(location=SimpleNamespace(x=p[0], y=p[1], z=0.0)), o) for p, o in zip(points, options)]
        return gps, world

    def input_data(self, t: float, frame: int, images: dict) -> dict:
        gnss = self.position(t) + fx.GNSS_X * self.forward()
        lat, lon = carla_geolocation(*gnss, *self.ref)
        compass = math.radians(self.yaw_deg) + math.pi / 2  # 0 = north (-y), clockwise
        imu = np.array([0.3, 0.2, 9.81, 0.0, 0.0, 0.01, compass])
        return {
            **{k: (frame, v) for k, v in images.items()},
            "GPS": (frame, np.array([lat, lon, 0.0])),
            "IMU": (frame, imu),
            "SPEED": (frame, {"speed": self.speed}),
        }


def colour_images() -> dict:
    """Camera c is uniform BGRA (10 c, 100, 200, 255): the JPEG round trip (quality 20) keeps it within 10 levels."""
    return {
        name: np.broadcast_to(np.array([10 * c, 100, 200, 255], np.uint8), (900, 1600, 4)).copy()
        for c, name in enumerate(CAMERAS)
    }


@pytest.fixture
def agent(monkeypatch):
    planner, loaded = build_planner("path_speed", 6), []
    monkeypatch.setattr(
        ModelPlanner, "from_checkpoint", staticmethod(lambda path, device="cpu": loaded.append(path) or planner)
    )
    agent = carla_agent.UniTeDCarlaAgent("localhost", 2000)
    drive = Drive()
    agent.set_global_plan(*drive.route())
    agent.setup("run/last.ckpt+bench2drive220_route0")
    assert loaded == ["run/last.ckpt"] and agent.route_name == "bench2drive220_route0"
    return agent, drive


def test_drive_plans_every_half_second_and_follows_the_plan(agent):
    agent, drive = agent
    frames, plans, plan = [], [], agent.planner.plan
    agent.planner.plan = lambda frame: frames.append(frame) or plans.append(plan(frame)) or plans[-1]
    images, controls = colour_images(), []
    ticks = [k * 0.05 for k in range(22)]
    for k, t in enumerate(ticks):
        controls.append(agent.run_step(drive.input_data(t, k, images), t))
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 0.5, 1.0])  # the model's 2 Hz
    assert agent.planner.memory is not None and not agent.planner.start  # carried over the route
    for f in frames:
        x, y = drive.position(f.timestamp)
        yaw = -math.radians(drive.yaw_deg)  # our axes: y and yaw flipped
        np.testing.assert_allclose(f.ego.ego2global[:2, 3], [x, -y], atol=1e-4)  # vehicle origin, not the GNSS
        assert math.atan2(f.ego.ego2global[1, 0], f.ego.ego2global[0, 0]) == pytest.approx(yaw, abs=1e-9)
        np.testing.assert_allclose(f.ego.velocity, [drive.speed, 0.0])
        np.testing.assert_allclose(f.ego.acceleration, [0.3, -0.2], rtol=1e-6)
        rgb = f.cameras.images.reshape(6, -1, 3).mean(1)
        np.testing.assert_allclose(rgb, [[200, 100, 10 * c] for c in range(6)], atol=10)  # RGB order
    assert [f.ego.command for f in frames] == [Command.STRAIGHT, Command.LEFT, Command.STRAIGHT]
    # the controls are the controller's on the latest plan at each tick's pose, steering at the route's next point
    # seen from the GNSS fix where the official controller does
    follower, plan_only = PlanFollower(), PlanFollower()
    gps, world = drive.route()
    route = RoutePlanner(np.array([[w.location.x, w.location.y] for w, _ in world]), [o for _, o in gps])
    overridden = 0
    for k, t in enumerate(ticks):
        x, y = drive.position(t)
        pose = np.array([x, -y, -math.radians(drive.yaw_deg)])
        if k % 10 == 0:
            follower.set_plan(plans[k // 10], pose)
            plan_only.set_plan(plans[k // 10], pose)
        target, _ = route.step(drive.position(t) + fx.GNSS_X * drive.forward())
        expected = follower.control(pose, drive.speed, np.array([target[0], -target[1]]))
        overridden += expected.steer != pytest.approx(plan_only.control(pose, drive.speed).steer, abs=1e-9)
        assert type(controls[k]) is VehicleControl
        assert (controls[k].throttle, controls[k].steer, controls[k].brake) == pytest.approx(
            (expected.throttle, expected.steer, expected.brake), abs=1e-6
        )
        assert 0 <= controls[k].throttle <= 0.75 and -1 <= controls[k].steer <= 1 and controls[k].brake in (0, 1)
    assert overridden  # the target steered at some tick: the test tells a plan-only controller apart


def test_bad_sensors_and_checkpoints_are_named(agent, monkeypatch):
    agent, drive = agent
    data = drive.input_data(0.0, 0, colour_images())
    data["CAM_BACK"] = (0, np.zeros((450, 800, 4), np.uint8))
    with pytest.raises(ValueError, match="sensor CAM_BACK: expected a \\(900, 1600, 4\\) uint8 BGRA image"):
        agent.run_step(data, 0.0)
    agent.route.options = [4, 99, 99, 99]
    with pytest.raises(ValueError, match="route RoadOption 99"):
        agent.run_step(drive.input_data(0.0, 0, colour_images()), 0.0)
    monkeypatch.setattr(
        ModelPlanner, "from_checkpoint", staticmethod(lambda path, device="cpu": build_planner("trajectory", 8))
    )
    with pytest.raises(ValueError, match="nav.ckpt: the model reads 8 cameras"):
        carla_agent.UniTeDCarlaAgent("localhost", 2000).setup("nav.ckpt")


@pytest.fixture
def installed_leaderboard(monkeypatch):
    """Stand-ins of ``carla.VehicleControl`` and the leaderboard's base class under their module paths."""

    class CarlaVehicleControl:
        def __init__(self, throttle=0.0, steer=0.0, brake=0.0):
            self.throttle, self.steer, self.brake = throttle, steer, brake

    class AutonomousAgent:
        def __init__(self, carla_host, carla_port, debug=False):
            self.track = None

    base = types.ModuleType("leaderboard.autoagents.autonomous_agent")
    base.AutonomousAgent, base.Track = AutonomousAgent, carla_agent.Track
    modules = {
        "carla": types.SimpleNamespace(VehicleControl=CarlaVehicleControl),
        "leaderboard": types.ModuleType("leaderboard"),
        "leaderboard.autoagents": types.ModuleType("leaderboard.autoagents"),
        "leaderboard.autoagents.autonomous_agent": base,
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    yield importlib.reload(carla_agent), AutonomousAgent, CarlaVehicleControl
    monkeypatch.undo()
    importlib.reload(carla_agent)


def test_leaderboard_classes_where_installed(installed_leaderboard):
    module, base, control = installed_leaderboard
    assert issubclass(module.UniTeDCarlaAgent, base)
    assert getattr(module, module.get_entry_point()) is module.UniTeDCarlaAgent  # leaderboard_evaluator's lookup
    out = module.vehicle_control(VehicleControl(throttle=0.5, steer=-0.2, brake=0.0))
    assert type(out) is control and (out.throttle, out.steer, out.brake) == (0.5, -0.2, 0.0)
