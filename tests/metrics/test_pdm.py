"""PDM score (v1 PDMS, v2 EPDMS) on hand-built scenes whose answers are known."""

import numpy as np
import pytest

from united.data.schema import SchemaError
from united.metrics.pdm import PDMScenario, PDMScorer
from united.metrics.pdm.common import WHEEL_BASE, initial_state
from united.metrics.pdm.common import StateIndex as S
from united.metrics.pdm.reference import observed_objects
from united.metrics.pdm.scenes import AgentSpec, RoadSpec, straight_clip
from united.metrics.pdm.scorer import normalised_progress
from united.metrics.pdm.simulation import interpolate_trajectory, simulate

T = np.arange(1, 9) * 0.5  # pose times [s]


def line(speed: float, y: float = 0.0, accel: float = 0.0) -> np.ndarray:
    """(8, 3) poses along +x at ``speed`` (optionally braking to a stop at ``accel`` < 0)."""
    if accel < 0:
        t_stop = speed / -accel
        tt = np.minimum(T, t_stop)
        x = speed * tt + 0.5 * accel * tt**2
    else:
        x = speed * T
    return np.stack([x, np.full(8, y), np.zeros(8)], -1)


def score(clip, traj, version="v1", **kw):
    return PDMScorer(version, **kw).score(PDMScenario.from_clip(clip), traj)


def test_leaving_the_road_gives_dac_0_and_pdms_0():
    traj = np.stack([T * 8.0, T * 2.5, np.full(8, 0.3)], -1)  # drifts 10 m left of a two-lane road
    r = score(straight_clip(), traj)
    assert r.dac == 0.0 and r.score == 0.0
    assert score(straight_clip(), line(10.0)).dac == 1.0


def test_driving_into_a_stopped_car_is_an_at_fault_collision():
    clip = straight_clip(agents=[AgentSpec(1, 25.0, 0.0)])
    r = score(clip, line(10.0))
    assert r.nc == 0.0 and r.score == 0.0


def test_being_rear_ended_is_not_at_fault():
    clip = straight_clip(ego_speed=5.0, agents=[AgentSpec(1, -9.0, 0.0, vx=12.0)])
    r = score(clip, line(5.0))
    # navsim's TTC does not inherit NC's not-at-fault tokens: the car that drives through the ego is caught ahead
    assert r.nc == 1.0 and r.ttc == 0.0


def test_hitting_a_static_cone_scores_half():
    clip = straight_clip(agents=[AgentSpec(1, 20.0, 0.0, label="traffic_cone", length=0.5, width=0.5)])
    assert score(clip, line(10.0)).nc == 0.5


def test_hard_braking_is_uncomfortable():
    clip = straight_clip(ego_speed=15.0)
    assert score(clip, line(15.0, accel=-6.0)).comfort == 0.0
    assert score(clip, line(15.0)).comfort == 1.0


def test_standing_still_in_free_traffic_has_no_progress():
    clip = straight_clip(ego_speed=0.0, agents=[AgentSpec(1, 10.0, 3.5, vx=8.0), AgentSpec(2, -20.0, 3.5, vx=8.0)])
    r = score(clip, np.zeros((8, 3)))
    assert r.ep == 0.0 and r.nc == 1.0 and r.dac == 1.0


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_expert_on_an_empty_straight_road_scores_about_one(version):
    clip = straight_clip(ego_speed=15.0)  # 15 m/s = the PDM-Closed fallback target speed
    r = score(clip, clip.current.ego_future.poses, version)
    assert abs(r.score - 1.0) < 0.02


def test_progress_normalisation_below_and_above_threshold():
    ones = np.ones(2)
    below = {"nc": ones, "dac": np.array([1.0, 0.0]), "progress": np.array([4.0, 3.0])}
    np.testing.assert_allclose(normalised_progress(below, "v1"), [1.0, 0.0])  # v1 zeroes failed proposals
    np.testing.assert_allclose(normalised_progress({**below, "ddc": ones, "tlc": ones}, "v2"), [1.0, 1.0])
    above = {"nc": ones, "dac": ones, "progress": np.array([20.0, 5.0])}
    np.testing.assert_allclose(normalised_progress(above, "v1"), [1.0, 0.25])
    # a scene where nothing can progress 5 m (car parked 9 m ahead): standing still keeps EP = 1
    clip = straight_clip(ego_speed=0.0, agents=[AgentSpec(1, 9.0, 0.0)])
    assert score(clip, np.zeros((8, 3))).ep == 1.0
    r = score(straight_clip(ego_speed=10.0), line(5.0))  # half the reference speed on a free road
    assert 0.3 < r.ep < 0.7


def test_red_light_crossed_fails_tlc_in_v2_only():
    road = RoadSpec(red_light=(26.0, 36.0))
    clip = straight_clip(road=road, human=line(10.0, accel=-2.5))  # the human stops before the light
    v2, v1 = score(clip, line(10.0), "v2"), score(clip, line(10.0), "v1")
    assert v2.tlc == 0.0 and v2.score == 0.0
    assert np.isnan(v1.tlc) and v1.score > 0.5
    assert score(clip, line(10.0, accel=-2.5), "v2").tlc == 1.0
    # false-positive filter: when the human crosses too, the agent is not penalised
    crossing_human = straight_clip(road=road)
    assert score(crossing_human, line(10.0), "v2").tlc == 1.0
    assert score(crossing_human, line(10.0), "v2", human_filter=False).tlc == 0.0


@pytest.mark.parametrize("offset, lk", [(0.6, 0.0), (0.4, 1.0)])
def test_lane_keeping_fails_after_two_seconds_off_centre(offset, lk):
    clip = straight_clip(road=RoadSpec(route_offset=-offset))  # the ego drives `offset` m left of the route
    assert score(clip, line(10.0), "v2", human_filter=False).lk == lk
    assert score(clip, line(10.0), "v2").lk == 1.0  # the human deviates too: the filter forgives it


def test_extended_comfort_of_two_identical_frames_is_one():
    prev = PDMScenario.from_clip(straight_clip(token="a", start_time=0.0))
    cur = PDMScenario.from_clip(straight_clip(token="b", start_time=0.5))
    scorer = PDMScorer("v2")
    assert scorer.score(cur, line(10.0), previous=(prev, line(10.0))).ec == 1.0
    assert scorer.score(cur, line(10.0), previous=(prev, line(10.0, accel=-3.0))).ec == 0.0
    r = scorer.score(cur, line(10.0))
    assert np.isnan(r.ec)  # no previous frame: EC and its weight drop out


def test_lqr_bicycle_tracks_a_gentle_curve():
    speed, radius = 10.0, 150.0
    heading = speed * T / radius
    poses = np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading], -1)
    start = initial_state(np.array([speed, 0.0]), np.zeros(2))
    start[7] = np.arctan(WHEEL_BASE / radius)  # feasible: already steering into the curve
    reference = interpolate_trajectory(poses, start)
    sim = simulate(reference[None], start)[0]
    assert np.linalg.norm(sim[:, :2] - reference[:, :2], axis=-1).max() < 0.3
    assert abs(sim[-1, 3] - speed) < 0.2


def test_initial_state_is_navsims_ego_status_state():
    """navsim's ego_status_to_ego_state: logged velocity / acceleration, steering angle and yaw rate 0, also on an
    arc (the tracker then starts straight, as in the official metric cache); the history has no yaw rate either."""
    speed, radius = 8.0, 30.0
    heading = speed / radius * T
    arc = np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading], -1)
    scenario = PDMScenario.from_clip(straight_clip(ego_speed=speed, human=arc))
    assert scenario.ego[S.VELOCITY_X] == pytest.approx(speed)
    assert scenario.ego[[S.STEERING_ANGLE, S.ANGULAR_VELOCITY, S.ANGULAR_ACCELERATION]].tolist() == [0.0, 0.0, 0.0]
    assert len(scenario.human_history) == 14 and not scenario.human_history[:, S.ANGULAR_VELOCITY :].any()


def test_tracks_interpolation_and_single_observation_quirk():
    agents = [
        AgentSpec(1, 10.0, 3.5, vx=4.0),
        AgentSpec(2, 30.0, 3.5, frames=(0,)),
        AgentSpec(3, 50.0, 3.5, vx=2.0, frames=(2, 3, 4)),
    ]
    sc = PDMScenario.from_clip(straight_clip(agents=agents))
    boxes = sc.tracks.boxes  # (51, 3, 5)
    np.testing.assert_allclose(boxes[3, 0, 0], 10.0 + 4.0 * 0.3, atol=1e-4)  # linear at 0.3 s
    assert np.isfinite(boxes[:, 1, 0]).all()  # seen once -> present at every step, unchanged
    np.testing.assert_allclose(boxes[:, 1, 0], 30.0, atol=1e-4)
    present = np.isfinite(boxes[:, 2, 0])
    assert present[10:21].all() and not present[:10].any() and not present[21:].any()
    assert sc.tracks.speed[5, 0] == pytest.approx(4.0, abs=1e-4)


def test_bad_input_is_rejected_with_a_clear_error():
    clip = straight_clip()
    with pytest.raises(ValueError, match="version"):
        PDMScorer("v3")
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        score(clip, np.zeros((8, 2)))
    clip.current.map.route = np.zeros((1, 3))
    with pytest.raises(SchemaError, match="map.route"):
        PDMScenario.from_clip(clip)


def test_polygon_ids_pair_lane_surfaces_where_geometry_cannot():
    """A lane whose drawn centerline lies outside its own surface: MapData.polygon_ids still finds it on route (a
    lane change into it keeps DDC 1); without ids the geometric pairing misses it and DDC drops."""
    t = np.arange(1, 9) * 0.5
    u = np.clip(t / 4.0, 0.0, 1.0)
    change = np.stack([10.0 * t, 3.5 * (3 * u**2 - 2 * u**3), np.zeros(8)], -1)
    results = []
    for with_ids in (True, False):
        clip = straight_clip(ego_speed=10.0, human=change)
        mp = clip.current.map
        mp.centerlines[1] = mp.centerlines[1] + np.array([0.0, 2.5])  # lane 1's line leaves its polygon
        if not with_ids:
            mp.polygon_ids = {}
        scenario = PDMScenario.from_clip(clip)
        assert len(scenario.route_lanes) == (2 if with_ids else 1)
        results.append(PDMScorer("v2", human_filter=False).score(scenario, change).ddc)
    assert results[0] == 1.0 and results[1] < 1.0


def test_polygon_ids_must_match_their_polygons():
    frame = straight_clip().current
    frame.map.polygon_ids["lane"] = frame.map.polygon_ids["lane"][:1]
    with pytest.raises(SchemaError, match=r"'map.polygon_ids\['lane'\]' has 1 ids for 2 polygons"):
        frame.validate()


@pytest.mark.parametrize("label, cap", [("car", 50), ("pedestrian", 25), ("bicycle", 10), ("traffic_cone", 50)])
def test_pdm_closed_observes_the_nearest_objects_of_each_class_up_to_its_cap(label, cap):
    """PDMObjectManager: the nearest 50 vehicles / 25 pedestrians / 10 bicycles / 50 static objects within 100 m."""
    agents = [AgentSpec(k, 10.0 + 1.5 * k, 30.0, label=label, length=0.5, width=0.5) for k in range(cap + 3)]
    agents.append(AgentSpec(999, 1.5, -101.0, label="bicycle", length=0.5, width=0.5))  # > 100 m from the centre
    scenario = PDMScenario.from_clip(straight_clip(agents=agents))
    kept = {scenario.tracks.tokens[k] for k in observed_objects(scenario.tracks)}
    assert kept == {str(k) for k in range(cap)}
