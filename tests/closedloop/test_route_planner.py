"""The route an agent is given (the leaderboard's key points and Bench2DriveZoo's RoutePlanner) and the controller's
steering override towards its target."""

from __future__ import annotations

import numpy as np
import pytest

from united.closedloop import runner
from united.closedloop.agents import build_driver
from united.closedloop.controller import PIDController
from united.closedloop.route_planner import (
    CHANGELANELEFT,
    LANEFOLLOW,
    LEFT,
    RIGHT,
    STRAIGHT,
    RoutePlanner,
    downsample_route,
)
from united.closedloop.routes import build_route, synthetic_routes


def straight(n: int) -> np.ndarray:
    return np.stack([np.arange(n, dtype=np.float64), np.zeros(n)], -1)


def test_key_points_every_50_m_and_where_the_option_changes():
    options = [LANEFOLLOW] * 120 + [LEFT] * 10 + [LANEFOLLOW] * 80  # 1 m hops through a left turn
    # the hop is counted only where no point is kept, so a point is kept at the 52nd metre after the last one
    assert downsample_route(straight(210), options) == [0, 52, 104, 120, 130, 182, 209]
    lane_change = [LANEFOLLOW] * 10 + [CHANGELANELEFT] + [LANEFOLLOW] * 9
    assert downsample_route(straight(20), lane_change) == [0, 10, 19]  # leaving a lane change keeps nothing
    assert downsample_route(straight(20), lane_change, sample_factor=4.0) == [0, 6, 10, 16, 19]


def test_route_planner_gives_the_next_point_after_those_passed():
    route = RoutePlanner(np.array([[0.0, 0], [10, 0], [20, 0], [30, 0]]), [4, 4, 1, 3])
    point, option = route.step(np.array([0.0, 0]))  # nothing within 4 m: the next point
    assert option == 4 and point.tolist() == [10, 0]
    assert route.step(np.array([9.0, 0]))[1] == 1  # point 1 passed
    assert route.step(np.array([25.0, 0]))[1] == 1  # 5 m from both: nothing passed
    assert route.step(np.array([29.0, 0]))[1] == 3
    point, option = route.step(np.array([45.0, 0]))
    assert option == 3 and point.tolist() == [30, 0] and route.first == 2  # the last two points stay
    with pytest.raises(ValueError, match="3 points but 2 RoadOptions"):
        RoutePlanner(np.zeros((3, 2)), [4, 4])


def test_synthetic_route_turns_only_on_junction_connectors():
    """Each dense point has the option of the lane under it; the key points include every junction entry / exit."""
    spec = synthetic_routes(120, 0, "val", 2, 200.0)[1]  # a right turn, then straight through a junction
    world, route = build_route(spec)
    net = world.network
    options = route.options.tolist()
    assert set(options) == {LANEFOLLOW, RIGHT, STRAIGHT}
    connectors = [lane for lane in net.lanes.values() if lane.connector]
    for k in np.flatnonzero(route.options != LANEFOLLOW):  # a junction point lies on a connector's centreline
        assert min(np.linalg.norm(lane.points - route.points[k], axis=1).min() for lane in connectors) < 1.0
    for option in (RIGHT, STRAIGHT):  # the heading change across the crossing gives its option
        k = np.flatnonzero(route.options == option)
        turn = np.degrees(np.angle(np.exp(1j * (route.yaw[k[-1] + 1] - route.yaw[k[0] - 1]))))
        assert turn < -35 if option == RIGHT else abs(turn) < 35
    ids = downsample_route(route.points, options)
    changes = np.flatnonzero(np.diff(route.options)) + 1
    assert set(changes.tolist()) <= set(ids) and ids[0] == 0 and ids[-1] == len(options) - 1
    assert np.diff(route.accum[ids]).max() < 52.5  # 1 m hops: the 52nd metre after a kept point
    planner = route.planner()
    np.testing.assert_allclose(planner.points, route.points[ids])


def test_controller_steers_at_the_target_where_it_turns_less_than_the_plan():
    veering = np.stack([np.arange(1.0, 9.0) * 3.0, np.arange(1.0, 9.0) * 1.8], -1)  # 31 degrees to the left
    ahead = np.array([40.0, 0.0])
    plan_only = PIDController().control(veering, 5.0, 5.0)
    assert plan_only.steer < -0.3  # left is negative steer
    assert PIDController().control(veering, 5.0, 5.0, target=ahead).steer == pytest.approx(0.0)
    # a target turning more than the plan leaves the plan's aim, as far as it is (beyond dist_thresh)
    wide = np.array([20.0, 40.0])
    assert PIDController().control(veering, 5.0, 5.0, target=wide).steer == pytest.approx(plan_only.steer)
    # ... but a near target (under 10 m ahead) off the plan's last segment by more than angle_thresh takes over
    near = np.array([5.0, -8.0])
    steer = PIDController().control(veering, 5.0, 5.0, target=near).steer
    assert steer > 0.3  # steers right, towards the target


def test_a_stop_plan_takes_a_near_target_as_the_official_controller():
    """A plan that stays at the ego has a zero last segment, whose official angle is atan2(0, 0) -> 1 (right): a
    near target (within 10 m ahead) is steered at unless its angle lies within angle_thresh of that 1."""
    stop = np.zeros((8, 2))
    assert PIDController().control(stop, 0.0, 1.0).steer == 0.0
    left = np.array([5.0, 5.0])  # 45 degrees left, 5 m ahead
    assert PIDController().control(stop, 0.0, 1.0, target=left).steer == pytest.approx(
        PIDController().control(np.tile(left, (8, 1)), 0.0, 1.0).steer
    )
    hard_right = np.array([0.5, -5.0])  # angle 0.94, within 0.3 of the zero segment's 1 (-1 with a signed zero)
    assert PIDController().control(stop, 0.0, 1.0, target=hard_right).steer == 0.0
    far = np.array([15.0, 15.0])
    assert PIDController().control(stop, 0.0, 1.0, target=far).steer == 0.0


def test_drive_route_hands_the_controller_the_route_target_unless_switched_off(monkeypatch):
    """The runner steps the route planner from the ego's box centre and passes its key point to the controller;
    ``DriveSettings(route_target=False)`` (the ``no_route_target`` diagnosis) drives on the plan alone."""
    seen = []
    command = runner.PlanFollower.command

    def spy(self, pose, speed, target=None):
        seen.append(target)
        return command(self, pose, speed, target)

    monkeypatch.setattr(runner.PlanFollower, "command", spy)
    spec = synthetic_routes(120, 0, "val", 1, 30.0)[0]
    route = build_route(spec)[1]
    key_points = route.points[downsample_route(route.points, route.options.tolist())]
    for on in (True, False):
        seen.clear()
        runner.drive_route(spec, build_driver("constant_velocity"), runner.DriveSettings(route_target=on))
        assert len(seen) > 20
        if on:
            assert all(any(np.array_equal(t, p) for p in key_points) for t in seen)
        else:
            assert all(t is None for t in seen)
