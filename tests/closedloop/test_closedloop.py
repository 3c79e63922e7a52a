"""Closed loop on the synthetic world: each leaderboard criterion on a hand-built case, the controller's tracking
on a curve, and the baselines' driving scores on short routes, read back by united.metrics.bench2drive."""

from __future__ import annotations

import json

import numpy as np
import pytest

from united.closedloop.controller import PIDController, Plan, PlanFollower, to_local
from united.closedloop.infractions import EgoSample, RedLights, RouteMonitor
from united.closedloop.routes import build_route, synthetic_routes
from united.closedloop.runner import DriveSettings, drive_routes, summary, write_results
from united.data.synthetic.roads import GREEN, RED
from united.data.synthetic.traffic import LABEL, SIZES
from united.data.synthetic.world import EGO_WHEELBASE, EgoControl
from united.metrics.bench2drive import bench2drive_scores, is_success, load_records, route_score

SPECS = synthetic_routes(120, 0, "val", 2, 60.0)


def empty_route(spec=SPECS[0]):
    """A route's world with every other road user removed (hand-built cases place their own)."""
    world, route = build_route(spec)
    world.fleet.keep(np.arange(len(world.fleet)) == 0)
    world.pedestrians, world.statics = [], []
    return world, route


def drive(world, monitor, command, steps: int) -> None:
    for _ in range(steps):
        if monitor.done:
            return
        world.step(command)
        monitor.update()


def sample_at(route, k: int, time: float, offset: float = 0.0, reverse: bool = False, speed: float = 5.0):
    """The ego's box centred on route point ``k`` (shifted ``offset`` m to the left), along or against the route."""
    yaw = route.yaw[k] + (np.pi if reverse else 0.0)
    xy = route.points[k] + offset * np.array([-np.sin(route.yaw[k]), np.cos(route.yaw[k])])
    return EgoSample(time, xy, float(yaw), speed, np.array([*xy, 0.9, 5.176, 2.297, 1.777, yaw]))


def replay(world, route, samples) -> RouteMonitor:
    """Feed hand-made ego samples to the distance-based criteria (no world stepping)."""
    monitor = RouteMonitor(world, route)
    for ego in samples:
        monitor.outside.update(ego)
        monitor.completion.update(ego)
        event = monitor.in_route.update(ego)
        if event:
            monitor.events.append(event)
            monitor.failure = "Agent deviated from the route"
            break
    return monitor


def test_rear_end_is_one_vehicle_collision_and_a_static_one_scores_0_65():
    world, route = empty_route()
    s_lead = float(world.fleet.s[0]) + 14.0
    world.fleet.add(world.network.route, s_lead, 0.0, 0.0, np.array(SIZES["car"]), 900, LABEL["car"])
    world.ego_v = 8.0
    monitor = RouteMonitor(world, route)
    drive(world, monitor, EgoControl(0.0, 0.0), 30)  # 24 m at 8 m/s: through the stopped car
    record = monitor.record("RouteScenario_1_rep0", "s", 3.0, 0.0)
    assert len(record["infractions"]["collisions_vehicle"]) == 1  # the overlap lasts several steps: counted once
    assert record["scores"]["score_penalty"] == pytest.approx(0.6)
    assert route_score(record) == pytest.approx(record["scores"]["score_composed"])

    world, route = empty_route()
    monitor = RouteMonitor(world, route)
    cone = world.ego_box().copy()
    cone[0] += 10 * np.cos(cone[6])
    cone[1] += 10 * np.sin(cone[6])
    world.statics = [type("Cone", (), {"track_id": 901, "box": lambda self, b=cone: b})()]
    world.ego_v = 0.05  # below the leaderboard's 0.1 m/s: a touch while (almost) standing is not the ego's fault
    world.ego_pose = world.ego_pose + np.array([10 * np.cos(world.ego_pose[2]), 10 * np.sin(world.ego_pose[2]), 0])
    monitor.update()
    assert not monitor.events
    world.ego_v = 5.0
    monitor.update()
    assert [e.key for e in monitor.events] == ["collisions_layout"]


def _red_and_green_times(world, key):
    ts = np.arange(0.0, 120.0, 0.5)
    states = np.array([world.network.arm_state(*key, t) for t in ts])
    return ts[states == RED][0], ts[states == GREEN][0]


def test_red_light_counts_once_when_the_tail_crosses_the_stop_line_and_never_on_green():
    world, _ = empty_route()
    lights = RedLights(world)
    i = 0
    red_t, green_t = _red_and_green_times(world, lights.keys[i])
    start, fwd = lights.centre[i], lights.direction[i]
    for t, expected in ((green_t, 0), (red_t, 1)):
        lights.last_light = None
        events = []
        for d in np.arange(-6.0, 10.0, 0.5):  # box centre from 6 m before to 10 m past the line
            xy = start + d * fwd
            yaw = float(np.arctan2(fwd[1], fwd[0]))
            event = lights.update(EgoSample(t, xy, yaw, 8.0, np.array([*xy, 0.9, 5.176, 2.297, 1.8, yaw])), 2.588)
            events += [event] if event else []
        assert len(events) == expected
    assert events[0].key == "red_light"
    # driving against the lane over the same line is not running its light
    lights.last_light = None
    back = [
        lights.update(EgoSample(red_t, start + d * fwd, float(np.arctan2(-fwd[1], -fwd[0])), 8.0, np.zeros(7)), 2.588)
        for d in np.arange(10.0, -6.0, -0.5)
    ]
    assert not any(back)


def test_leaving_the_road_is_outside_lanes_then_a_route_deviation():
    world, route = empty_route()
    along = [sample_at(route, k, 0.1 * k, offset=0.8) for k in range(len(route.points))]
    past_end = sample_at(route, -1, 10.0, offset=0.8)
    past_end.location = past_end.location + past_end.forward  # 1 m beyond the target
    on_lane = replay(world, route, along + [past_end])
    assert on_lane.outside.wrong == 0 and on_lane.completion.success and not on_lane.events
    off = replay(world, route, [sample_at(route, k, 0.1 * k, offset=-20.0) for k in range(len(route.points))])
    record = off.record("RouteScenario_1_rep0", "s", 6.0, 0.0)
    assert record["status"] == "Failed - Agent deviated from the route"
    assert len(record["infractions"]["route_dev"]) == 1
    assert off.outside.percentage == pytest.approx(100.0)  # every metre driven was off the road
    assert record["scores"]["score_penalty"] == pytest.approx(0.0)
    assert route_score(record) == pytest.approx(record["scores"]["score_composed"])


def oncoming(monitor, route, k: int) -> np.ndarray:
    """The nearest point of a lane heading against route point ``k`` (outside junctions)."""
    out = monitor.outside
    against = (np.abs(np.angle(np.exp(1j * (out.yaw - route.yaw[k])))) > np.radians(150)) & ~out.junction
    a, d = out.a[against], out.b[against] - out.a[against]
    t = np.clip(((route.points[k] - a) * d).sum(1) / (d * d).sum(1), 0, 1)
    foot = a + t[:, None] * d
    return foot[np.argmin(np.linalg.norm(foot - route.points[k], axis=1))]


def test_wrong_way_lane_counts_as_outside_the_route_lanes():
    world, route = empty_route()
    monitor = RouteMonitor(world, route)
    half = len(route.points) // 2
    samples = [sample_at(route, k, 0.1 * k) for k in range(half)]
    for k in range(half, half + 10):  # then 10 m in the oncoming lane, heading along the route
        ego = sample_at(route, k, 0.1 * k)
        ego.location = oncoming(monitor, route, k)
        samples.append(ego)
    monitor = replay(world, route, samples)
    assert monitor.outside.wrong == pytest.approx(10.0, abs=1.5)
    assert 0 < monitor.outside.percentage < 100
    message = monitor.record("RouteScenario_1_rep0", "s", 1.0, 0.0)["infractions"]["outside_route_lanes"][0]
    assert route_score(
        {"infractions": {"outside_route_lanes": [message]}, "scores": {"score_route": 100.0}}
    ) == pytest.approx(100 - round(monitor.outside.percentage, 2))  # the reader parses the official message


def test_timeout_of_a_creeping_ego_and_blocked_of_a_standing_one():
    world, route = empty_route()
    monitor = RouteMonitor(world, route, min_timeout=3.0)
    world.ego_v = 0.3  # above the blocked threshold (0.1 m/s), far below 10 % of the speed limit
    drive(world, monitor, EgoControl(0.0, 0.0), 200)
    record = monitor.record("RouteScenario_1_rep0", "s", 0.0, 0.0)
    assert record["status"] == "Failed - Agent timed out" and record["infractions"]["route_timeout"]
    assert not record["infractions"]["vehicle_blocked"]
    # the limit grew with the metres advanced: 3 s + ~1.5 m / (0.1 x limit)
    assert 3.0 < world.time - 2.0 < 3.0 + 2.0 / (0.1 * route.speed_limit.min()) + 0.2

    world, route = empty_route()
    monitor = RouteMonitor(world, route)
    world.ego_v = 0.0
    drive(world, monitor, EgoControl(0.0, 0.0), 700)
    record = monitor.record("RouteScenario_1_rep0", "s", 0.0, 0.0)
    assert record["status"] == "Failed - Agent got blocked" and record["scores"]["score_route"] < 2
    assert 60.0 < world.time - 2.0 < 60.3


def test_controller_tracks_a_curve_within_a_bound():
    """The PID controller on a 30 m radius arc at 8 m/s, re-planned every 0.5 s as in the loop."""
    radius, v = 30.0, 8.0

    def arc_plan(pose):  # 8 waypoints at 0.5 s ahead of the nearest point of the circle centred (0, R)
        s = (np.arctan2(pose[1] - radius, pose[0]) + np.pi / 2) * radius + v * 0.5 * np.arange(1, 9)
        ang = s / radius - np.pi / 2
        pts = to_local(np.stack([radius * np.cos(ang), radius + radius * np.sin(ang)], -1), pose)
        return Plan(np.concatenate([pts, np.zeros((8, 1))], 1))

    pose, speed, follower, err, speeds = np.zeros(3), 6.0, PlanFollower(PIDController()), [], []
    for k in range(200):
        if k % 5 == 0:
            follower.set_plan(arc_plan(pose), pose)
        cmd = follower.command(pose, speed)
        pose = np.array(
            [
                pose[0] + speed * np.cos(pose[2]) * 0.1,
                pose[1] + speed * np.sin(pose[2]) * 0.1,
                pose[2] + speed / EGO_WHEELBASE * np.tan(cmd.steering) * 0.1,
            ]
        )
        speed = max(0.0, speed + cmd.acceleration * 0.1)
        err.append(np.hypot(pose[0], pose[1] - radius) - radius)
        speeds.append(speed)
    assert np.abs(err[50:]).max() < 0.5  # after 5 s: within half a metre of the arc
    assert np.abs(np.array(speeds[50:]) - v).max() < 0.5
    assert pose[0] ** 2 + (pose[1] - radius) ** 2 > 0  # drove round: 200 steps at 8 m/s = 160 m > the circumference
    assert abs(err[-1]) < 0.5


def test_expert_near_ds_100_and_stationary_blocked_records_read_by_bench2drive(tmp_path):
    expert = drive_routes(SPECS, DriveSettings(video_dir=str(tmp_path / "videos")), agent="expert", video_routes=1)
    scores = summary(expert)
    assert scores["DS"] > 90 and scores["RC"] > 95
    gif = tmp_path / "videos" / f"{SPECS[0].route_id}.gif"
    assert gif.stat().st_size > 0 and not (tmp_path / "videos" / f"{SPECS[1].route_id}.gif").exists()
    stationary = drive_routes(SPECS[:1], DriveSettings(), agent="stationary")
    assert stationary[0]["status"] == "Failed - Agent got blocked"
    # what it rolls while braking from its start speed: a few metres of the 60
    assert stationary[0]["scores"]["score_route"] < 10 and summary(stationary)["DS"] < 10
    path = write_results(tmp_path / "results.json", expert + stationary)
    records = load_records(path)  # the leaderboard layout, read unchanged
    assert json.loads(path.read_text())["_checkpoint"]["progress"] == [3, 3]
    for r in records:
        assert route_score(r) == pytest.approx(r["scores"]["score_composed"])
        assert is_success(r) == (r["status"] == "Perfect")
    assert bench2drive_scores(records, n_routes=3)["DS"] == pytest.approx(
        np.mean([r["scores"]["score_composed"] for r in records])
    )


def test_route_starts_where_the_recorded_scene_starts():
    world, route = build_route(SPECS[0])
    assert np.linalg.norm(world.ego_box()[:2] - route.points[0]) < 0.5
    assert route.length == pytest.approx(60.0) and world.time == pytest.approx(2.0)
    assert np.allclose(np.diff(route.accum)[:-1], 1.0)
    with pytest.raises(ValueError, match="routes.split"):
        synthetic_routes(120, 0, "holdout", 2, 60.0)


def test_a_stop_plan_brakes_straight():
    """A plan that stays at the ego (stationary) brakes without steering (the official atan2(0, 0) steers right)."""
    control = PIDController().control(np.zeros((8, 2)), 0.0, 5.0)
    assert control.brake == 1.0 and control.throttle == 0.0 and control.steer == 0.0


def test_speed_pid_steps_while_braking_as_the_official_controller():
    """team_code/pid_controller.py steps the speed PID before zeroing the throttle of a braking step, so a brake
    pushes a zero delta into its integral window: the throttle after a long brake holds no memory of old deltas."""
    straight = np.stack([np.arange(1.0, 9.0) * 2.0, np.zeros(8)], -1)
    controller = PIDController()
    controller.control(straight, 4.0, 3.0)  # throttle: delta clipped to 0.25
    assert controller.speed_pid.window[-1] == pytest.approx(0.25)
    control = controller.control(straight, 4.0, 5.0)  # 5 / 4 > brake_ratio 1.1: brake
    assert control.brake == 1.0 and control.throttle == 0.0
    assert list(controller.speed_pid.window)[-2:] == pytest.approx([0.25, 0.0])
    for _ in range(40):  # a window's length of brakes, then the same throttle step as a fresh controller's
        controller.control(straight, 4.0, 5.0)
    assert controller.control(straight, 4.0, 3.0).throttle == pytest.approx(
        PIDController().control(straight, 4.0, 3.0).throttle
    )
