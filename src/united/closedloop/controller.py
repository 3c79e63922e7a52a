"""Following a plan in closed loop: Bench2DriveZoo's PID controller (team_code/pid_controller.py, the
controller of its UniAD / VAD agents) and the mapping of a CARLA-style control onto the synthetic world's
kinematic bicycle.

Both planning flavours use the same controller: the steering PID aims at a point of the plan about
``aim_dist`` ahead (the trajectory's waypoints, or the decoupled flavour's path), the speed PID tracks a
desired speed (the waypoints' mean speed, or the mean of the decoupled flavour's speed profile). The plan is
made every 0.5 s and held in the world frame; between frames it is re-expressed in the current ego frame at
the world's 10 Hz. As Bench2DriveZoo's agents, the steering aims at the route's next key point instead (the
``target`` of ``united.closedloop.route_planner.RoutePlanner``) where that turns less than the plan, or where the
plan's last segment points away from a target less than 10 m ahead.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from united.data.schema import FRAME_DT
from united.data.synthetic.world import EGO_WHEELBASE, EgoControl

# World on Rails' fit of CARLA's ego car (carla_garage team_code/autopilot.py EgoModel): wheel angle per unit
# steer, brake deceleration, and its bicycle's axle distances (front, rear of the reference point).
STEER_GAIN, BRAKE_DECEL = 0.36848336, 4.952399
WOR_FRONT, WOR_REAR = -0.090769015, 1.4178275
# Acceleration at full throttle and a linear drag: our choice (World on Rails' throttle fit of 0.56 m/s^2 per
# unit throttle is too weak to reach urban speeds); with them the car coasts down at about 0.5 m/s^2 at 10 m/s.
THROTTLE_ACCEL, DRAG = 4.0, 0.05
MIN_AIM = 0.5  # metres: nearer aim points give no steering direction (our guard)


class PID:
    """team_code/pid_controller.py ``PID``: the integral is the mean of a window of the last ``n`` errors."""

    def __init__(self, kp: float, ki: float, kd: float, n: int) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.window = deque([0.0] * n, maxlen=n)

    def step(self, error: float) -> float:
        self.window.append(float(error))
        return self.kp * error + self.ki * float(np.mean(self.window)) + self.kd * (self.window[-1] - self.window[-2])


@dataclass
class VehicleControl:
    """The fields of CARLA's ``carla.VehicleControl`` that the controller sets (steer > 0 turns right)."""

    throttle: float = 0.0
    steer: float = 0.0
    brake: float = 0.0


class PIDController:
    """team_code/pid_controller.py ``PIDController`` with its default constants, the route target's steering
    override included (module docstring). Its brake is on or off, which the VAD agent's post-processing keeps."""

    def __init__(
        self,
        turn: tuple[float, float, float, int] = (0.75, 0.75, 0.3, 40),
        speed: tuple[float, float, float, int] = (5.0, 0.5, 1.0, 40),
        max_throttle: float = 0.75,
        brake_speed: float = 0.4,
        brake_ratio: float = 1.1,
        clip_delta: float = 0.25,
        aim_dist: float = 4.0,
        angle_thresh: float = 0.3,
        dist_thresh: float = 10.0,
    ) -> None:
        self.turn_pid, self.speed_pid = PID(*turn), PID(*speed)
        self.max_throttle, self.brake_speed, self.brake_ratio = max_throttle, brake_speed, brake_ratio
        self.clip_delta, self.aim_dist = clip_delta, aim_dist
        self.angle_thresh, self.dist_thresh = angle_thresh, dist_thresh

    def aim(self, points: np.ndarray) -> np.ndarray:
        """The point whose segment midpoint lies nearest ``aim_dist`` from the ego (the official selection)."""
        if len(points) < 2:
            return points[0]
        norms = np.linalg.norm((points[1:] + points[:-1]) / 2, axis=1)
        return points[int(np.argmin(np.abs(norms - self.aim_dist)))]

    def control(
        self, points: np.ndarray, desired_speed: float, speed: float, target: np.ndarray | None = None
    ) -> VehicleControl:
        """``points`` (P, 2) of the plan and the route's ``target`` point (2,) in the current ego frame (x forward,
        y left); without a target the steering follows the plan alone."""
        points = np.asarray(points, np.float64)
        aim = self.aim(points)
        # a plan that stays at the ego (a stop) has no direction: the official atan2(0, 0) would steer full right
        angle = _angle(aim) if np.hypot(*aim) > MIN_AIM else 0.0
        if target is not None:
            # the official choice "removing outlier predictions": the target where it turns less, or where the
            # plan's last segment points away from a near target
            angle_last = _angle(points[-1] - points[-2]) if len(points) >= 2 else angle
            angle_target = _angle(np.asarray(target, np.float64))
            if abs(angle_target) < abs(angle) or (
                abs(angle_target - angle_last) > self.angle_thresh and target[0] < self.dist_thresh
            ):
                angle = angle_target
        steer = float(np.clip(self.turn_pid.step(angle), -1.0, 1.0))
        brake = desired_speed < self.brake_speed or speed / desired_speed > self.brake_ratio
        delta = float(np.clip(desired_speed - speed, 0.0, self.clip_delta))
        # the speed PID steps while braking too (the official order): its window then forgets the old deltas
        throttle = float(np.clip(self.speed_pid.step(delta), 0.0, self.max_throttle))
        throttle = 0.0 if brake else throttle
        return VehicleControl(throttle=throttle, steer=steer, brake=float(brake))


def _angle(point: np.ndarray) -> float:
    """The official steering angle of an ego-frame point (x forward, y left), computed in its right / forward
    frame: degrees(pi/2 - atan2(forward, right)) / 90, > 0 to the right. ``0.0 - y`` keeps the official +0.0 where y
    is 0: a zero segment (a stop) then has the official angle 1, not -1."""
    return float(np.degrees(np.pi / 2 - np.arctan2(point[0], 0.0 - point[1])) / 90)


def waypoint_speed(waypoints: np.ndarray, dt: float = FRAME_DT) -> float:
    """Desired speed of a trajectory as the official controller reads it: the mean speed between its waypoints."""
    if len(waypoints) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(waypoints[:, :2], axis=0), axis=1).sum() / dt / (len(waypoints) - 1))


def wheel_angle(steer: float) -> float:
    """Front wheel angle (rad, > 0 left) of our bicycle (wheelbase 3.089 m) that turns on the curvature of World on
    Rails' CARLA bicycle at CARLA ``steer`` (> 0 right)."""
    beta = np.arctan(WOR_REAR / (WOR_FRONT + WOR_REAR) * np.tan(STEER_GAIN * steer))
    return -float(np.arctan(np.sin(beta) / WOR_REAR * EGO_WHEELBASE))


def to_ego_control(control: VehicleControl, speed: float) -> EgoControl:
    """CARLA-style throttle / brake / steer -> the world's acceleration and front wheel angle."""
    accel = THROTTLE_ACCEL * control.throttle - BRAKE_DECEL * control.brake - DRAG * speed
    return EgoControl(acceleration=float(accel), steering=wheel_angle(control.steer))


def to_local(points_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(P, 2) world points -> the frame of ``pose`` = (x, y, yaw)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(points_world, np.float64)[:, :2] - pose[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def to_world(points_local: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(P, 2) points in the frame of ``pose`` -> world."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    p = np.asarray(points_local, np.float64)[:, :2]
    return np.stack([pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]], -1)


@dataclass
class Plan:
    """A planner's output in its ego frame at planning time. ``trajectory`` (K, 3) x, y, yaw at 0.5 s steps;
    the decoupled flavour adds ``path`` (P, 2) every 1 m and ``speed`` (S,) at 0.5 s steps, which the controller
    then follows instead of the trajectory."""

    trajectory: np.ndarray
    path: np.ndarray | None = None
    speed: np.ndarray | None = None

    def aim_points(self) -> np.ndarray:
        return self.path if self.path is not None else self.trajectory[:, :2]

    def desired_speed(self) -> float:
        return float(np.mean(self.speed)) if self.speed is not None else waypoint_speed(self.trajectory)


class PlanFollower:
    """Holds the latest plan in the world frame and turns it into an EgoControl at every world step."""

    def __init__(self, controller: PIDController | None = None) -> None:
        self.controller = controller or PIDController()
        self.points_world: np.ndarray | None = None
        self.speed_target = 0.0
        self.last: VehicleControl | None = None

    def set_plan(self, plan: Plan, pose: np.ndarray) -> None:
        self.points_world = to_world(plan.aim_points(), pose)
        self.speed_target = plan.desired_speed()

    def control(self, pose: np.ndarray, speed: float, target: np.ndarray | None = None) -> VehicleControl:
        """The CARLA-style control at ``pose`` (world x, y, yaw) and ``speed`` (m/s), given the route's ``target``
        point (world x, y) when there is one."""
        if self.points_world is None:
            raise RuntimeError("PlanFollower.control before any set_plan")
        local_target = None if target is None else to_local(np.asarray(target)[None], pose)[0]
        self.last = self.controller.control(to_local(self.points_world, pose), self.speed_target, speed, local_target)
        return self.last

    def command(self, pose: np.ndarray, speed: float, target: np.ndarray | None = None) -> EgoControl:
        return to_ego_control(self.control(pose, speed, target), speed)
