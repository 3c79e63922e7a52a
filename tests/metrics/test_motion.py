import numpy as np
import pytest

from united.data.schema import AGENT_CLASSES
from united.metrics.motion import greedy_match, motion_metrics

CAR, TRUCK, PED = (AGENT_CLASSES.index(n) for n in ("car", "truck", "pedestrian"))


def _box(x, y):
    return [x, y, 0, 4, 2, 1.5, 0]


def test_hand_computed_min_ade_fde_mr_epa():
    t = np.arange(1, 13, dtype=float)
    gt_future = np.stack([np.stack([t, np.zeros(12)], -1), np.stack([t, np.full(12, 10.0)], -1)])  # (2, 12, 2)
    # car 0: mode A offset 1 m laterally everywhere (FDE 1), mode B exact but final point off by 3 m (FDE 3)
    mode_a = gt_future[0] + [0, 1.0]
    mode_b = gt_future[0].copy()
    mode_b[-1] += [3.0, 0]
    # truck (car group): single mode 3 m off at every step -> minFDE 3, a miss
    sample = {
        "pred_boxes": np.array([_box(0.5, 0), _box(0, 10.5), _box(30, 30)]),
        "pred_scores": np.array([0.9, 0.8, 0.7]),
        "pred_labels": np.array([CAR, TRUCK, CAR]),  # the third is a false positive
        "pred_trajs": np.stack(
            [np.stack([mode_a, mode_b]), np.stack([gt_future[1] + [3, 0]] * 2), np.zeros((2, 12, 2))]
        ),
        "gt_boxes": np.array([_box(0, 0), _box(0, 10)]),
        "gt_labels": np.array([CAR, TRUCK]),
        "gt_future": gt_future,
        "gt_future_mask": np.ones((2, 12), bool),
    }
    res = motion_metrics([sample])["car"]
    assert res["minADE"] == pytest.approx((1.0 + 3.0) / 2)  # best mode chosen by FDE (mode A: ADE 1, not B: 0.25)
    assert res["minFDE"] == pytest.approx((1.0 + 3.0) / 2)
    assert res["MR"] == pytest.approx(0.5)  # car 0: max err of A is 1 m; truck: 3 m > 2
    assert res["EPA"] == pytest.approx((1 - 0.5 * 1) / 2)
    assert np.isnan(motion_metrics([sample])["pedestrian"]["EPA"])  # no pedestrian GT


def test_invalid_steps_are_ignored():
    gt_future = np.zeros((1, 12, 2))
    gt_future[0, 6:] = 100.0  # garbage beyond the valid horizon
    mask = np.zeros((1, 12), bool)
    mask[0, :6] = True
    sample = {
        "pred_boxes": np.array([_box(0, 0)]),
        "pred_scores": np.array([1.0]),
        "pred_labels": np.array([PED]),
        "pred_trajs": np.full((1, 1, 12, 2), 0.5),
        "gt_boxes": np.array([_box(0, 0)]),
        "gt_labels": np.array([PED]),
        "gt_future": gt_future,
        "gt_future_mask": mask,
    }
    res = motion_metrics([sample])["pedestrian"]
    assert res["minFDE"] == pytest.approx(np.hypot(0.5, 0.5)) and res["EPA"] == pytest.approx(1.0)


def test_greedy_match_prefers_higher_score():
    m = greedy_match(np.array([[0.5, 0], [0.1, 0]]), np.array([0.2, 0.9]), np.array([[0.0, 0.0]]))
    assert m.tolist() == [-1, 0]
