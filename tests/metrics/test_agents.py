"""Baseline planner agents: interface, registry and their scores on a hand-built road."""

import numpy as np
import pytest

from united.agents import AGENTS, ConstantVelocityAgent, ExpertAgent, StationaryAgent, build_agent
from united.metrics.pdm import PDMScenario, PDMScorer
from united.metrics.pdm.scenes import straight_clip


def test_registry_and_plan_shapes():
    assert set(AGENTS) == {"expert", "constant_velocity", "stationary"}
    clip = straight_clip(ego_speed=8.0)
    for name in AGENTS:
        agent = build_agent(name)
        agent.reset()
        assert agent.plan(clip.current).trajectory.shape == (8, 3) and not agent.needs_images
    with pytest.raises(KeyError, match="unknown agent"):
        build_agent("idm")


def test_constant_velocity_holds_speed_and_heading():
    clip = straight_clip(ego_speed=8.0)
    clip.current.ego.velocity = np.array([6.0, 8.0])  # speed 10 in any direction -> straight ahead
    poses = ConstantVelocityAgent().plan(clip.current).trajectory
    np.testing.assert_allclose(poses[:, 0], 10.0 * 0.5 * np.arange(1, 9))
    np.testing.assert_allclose(poses[:, 1:], 0.0)


def test_expert_and_stationary():
    clip = straight_clip(ego_speed=8.0)
    np.testing.assert_array_equal(ExpertAgent().plan(clip.current).trajectory, clip.current.ego_future.poses)
    np.testing.assert_array_equal(StationaryAgent().plan(clip.current).trajectory, np.zeros((8, 3)))


def test_baselines_rank_as_expected_on_a_free_road():
    clip = straight_clip(ego_speed=15.0)
    scenario, scorer = PDMScenario.from_clip(clip), PDMScorer("v1")
    scores = {n: scorer.score(scenario, build_agent(n).plan(clip.current).trajectory).score for n in AGENTS}
    assert scores["expert"] > 0.98 and scores["constant_velocity"] > 0.98
    assert scores["stationary"] < 0.6  # braking from 15 m/s: uncomfortable and little progress
