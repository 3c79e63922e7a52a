import numpy as np
import pytest

from united.metrics.planning import planning_errors, summarise


def _gt():
    t = 0.5 * np.arange(1, 9)
    return np.stack([5.0 * t, np.zeros(8), np.zeros(8)], -1)  # 5 m/s straight, (8, 3)


def test_l2_both_conventions_hand_computed():
    gt = _gt()
    pred = gt.copy()
    pred[:, 1] += 0.1 * np.arange(1, 9)  # lateral error 0.1, 0.2, ... m
    no_agents = (np.zeros((0, 7)), np.zeros((0, 12, 2)), np.zeros((0, 12), bool))
    l2, col = planning_errors(pred, gt, np.ones(8, bool), *no_agents)
    res = summarise(l2[None], col[None])
    assert res["l2_at_1s"] == pytest.approx(0.2) and res["l2_at_3s"] == pytest.approx(0.6)
    assert res["l2_avg_1s"] == pytest.approx(0.15) and res["l2_avg_2s"] == pytest.approx(0.25)
    assert res["l2_avg_3s"] == pytest.approx(0.35) and res["l2_avg"] == pytest.approx(0.25)
    assert res["collision_avg"] == 0.0


def test_collision_counts_only_when_gt_is_free():
    gt = _gt()
    pred = gt.copy()
    pred[:, 1] = 3.0  # the plan drifts 3 m to the left from the first step
    agent = np.array([[7.5, 3.0, 0, 4.0, 1.8, 1.5, 0.0], [7.5, 0.0, 0, 4.0, 1.8, 1.5, 0.0]])
    fut = np.zeros((2, 12, 2))
    fut[0] = [7.5, 3.0]  # parked on the planned path (hit at 1.5 s ... when the ego reaches x = 7.5 - 4)
    fut[1] = [100.0, 0.0]
    fut[1, 3] = [gt[3, 0] + 0.5, 1.5]  # between both paths at 2 s: the GT collides too, so that step is not counted
    mask = np.ones((2, 12), bool)
    l2, col = planning_errors(pred, gt, np.ones(8, bool), agent, fut, mask)
    # ego centre x = 2.5 * (k + 1) + 0.5, half length 2.042; agent spans x 5.5..9.5 -> overlap at k = 1, 2, 3
    assert col.tolist() == [False, True, True, False, False, False]
    res = summarise(l2[None], col[None])
    assert res["collision_at_1s"] == 1.0 and res["collision_at_2s"] == 0.0
    assert res["collision_avg_1s"] == pytest.approx(0.5) and res["collision_avg_2s"] == pytest.approx(0.5)
    assert res["collision_avg_3s"] == pytest.approx(2 / 6)


def test_incomplete_gt_is_skipped():
    mask = np.ones(8, bool)
    mask[4] = False
    empty = (np.zeros((0, 7)), np.zeros((0, 12, 2)), np.zeros((0, 12), bool))
    assert planning_errors(_gt(), _gt(), mask, *empty) is None
