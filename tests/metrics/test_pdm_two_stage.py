"""Two-stage (pseudo closed-loop) EPDMS aggregation, navsim run_pdm_score.py + scene_aggregator.py, by hand."""

import math

import numpy as np
import pytest

from united.data.geometry import pose_matrix
from united.metrics.pdm import TwoStageMapping, parse_mappings, share_pair_comfort, two_stage_scores
from united.metrics.pdm.two_stage import endpoint, gaussian_weights, start_point

E045 = math.exp(-(0.3**2) / (2 * 0.1))  # d = 0.3 m
E080 = math.exp(-(0.4**2) / (2 * 0.1))  # d = 0.4 m


def _row(score: float, **cols) -> dict:
    base = {
        "score": score,
        "nc": 1.0,
        "dac": 1.0,
        "ddc": 1.0,
        "tlc": 1.0,
        "ttc": 1.0,
        "ep": 1.0,
        "lk": 1.0,
        "hc": 1.0,
        "ec": 1.0,
    }
    return {**base, **cols}


def test_gaussian_weights_and_uniform_fallback():
    w = gaussian_weights([0.0, 0.0], [[0.0, 0.0], [0.3, 0.0], [0.0, -0.4]])
    assert w == pytest.approx(np.array([1.0, E045, E080]) / (1.0 + E045 + E080))
    # 2 m and 3 m away: exp(-20) + exp(-45) ~ 2e-9 is "close to 0" for np.isclose -> uniform, as navsim
    assert gaussian_weights([0.0, 0.0], [[2.0, 0.0], [0.0, 3.0]]) == pytest.approx([0.5, 0.5])
    assert gaussian_weights([np.nan, np.nan], [[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]]) == pytest.approx([1 / 3] * 3)
    assert len(gaussian_weights([0.0, 0.0], np.zeros((0, 2)))) == 0


def test_endpoint_is_the_last_planned_pose_in_the_global_frame():
    traj = np.array([[2.0, 0.5, 0.1], [4.0, 1.0, 0.2]])
    ego2global = pose_matrix(100.0, 50.0, np.pi / 2)
    assert endpoint(traj, ego2global) == pytest.approx([99.0, 54.0])  # (4, 1) rotated by 90 deg
    assert endpoint(traj, np.array([100.0, 50.0, np.pi / 2])) == pytest.approx([99.0, 54.0])
    assert start_point(ego2global) == pytest.approx([100.0, 50.0])


MAPPINGS = parse_mappings(
    [
        ["A", "B", [["A1", "B1"], ["A2", "B2"]]],
        ["C", "D", [["C1", "D1"]]],
    ]
)
ROWS = {
    "A": _row(0.8),
    "B": _row(0.6),
    "A1": _row(1.0, nc=0.0),
    "A2": _row(0.5),
    "B1": _row(0.2),
    "B2": _row(0.4),
    "C": _row(1.0),
    "D": _row(0.5),
    "C1": _row(0.9),
    "D1": _row(0.7),
}
ENDPOINTS = {"A": [10.0, 0.0], "B": [5.0, 0.0], "C": [0.0, 0.0], "D": [0.0, 0.0]}
STARTS = {
    "A1": [10.0, 0.0],
    "A2": [10.0, 0.3],  # 0 and 0.3 m from A's endpoint
    "B1": [5.0, 3.0],
    "B2": [5.0, 2.0],  # 3 and 2 m from B's: uniform
    "C1": [50.0, 0.0],
    "D1": [0.0, 0.0],
}  # single scenes: weight 1 whatever the distance
W_A1, W_A2 = 1 / (1 + E045), E045 / (1 + E045)


def test_parse_mappings():
    assert MAPPINGS[0] == TwoStageMapping("A", "B", (("A1", "B1"), ("A2", "B2")))
    assert MAPPINGS[0].pairs == [("A", "B"), ("A1", "B1"), ("A2", "B2")]


def test_group_product_and_pair_average():
    res = two_stage_scores(ROWS, ENDPOINTS, STARTS, MAPPINGS)
    stage2_a = W_A1 * 1.0 + W_A2 * 0.5
    m1 = (0.8 * stage2_a + 0.6 * (0.2 + 0.4) / 2) / 2
    m2 = (1.0 * 0.9 + 0.5 * 0.7) / 2
    assert res["combined"]["score"] == pytest.approx((m1 + m2) / 2)
    assert res["weights"] == pytest.approx({"A1": W_A1, "A2": W_A2, "B1": 0.5, "B2": 0.5, "C1": 1.0, "D1": 1.0})
    # every column is aggregated the same way: NC only A1 fails -> A's group is 1 x W_A2
    assert res["combined"]["nc"] == pytest.approx(((W_A2 + 1.0) / 2 + 1.0) / 2)
    assert res["stage_one"]["score"] == pytest.approx((0.8 + 0.6 + 1.0 + 0.5) / 4)
    assert res["stage_two"]["score"] == pytest.approx((stage2_a + 0.3 + 0.9 + 0.7) / 4)
    assert res["valid"] and res["missing"] == [] and res["n_mappings_scored"] == 2


def test_missing_stage_two_scenes():
    mappings = [*MAPPINGS, TwoStageMapping("E", "F", (("E1", "F1"), ("E2", "F2")))]
    rows = {**ROWS, "E": _row(1.0), "F": _row(1.0), "E1": _row(0.0)}  # E2, F1, F2 were not scored
    res = two_stage_scores(
        rows, {**ENDPOINTS, "E": [0.0, 0.0], "F": [0.0, 0.0]}, {**STARTS, "E1": [9.0, 9.0]}, mappings
    )
    full = two_stage_scores(ROWS, ENDPOINTS, STARTS, MAPPINGS)
    # E's group keeps E1 alone (weight 1), F's group is empty -> NaN -> the mapping drops out of the mean
    assert res["weights"]["E1"] == 1.0
    assert res["combined"]["score"] == pytest.approx(full["combined"]["score"])
    assert res["n_mappings"] == 3 and res["n_mappings_scored"] == 2
    assert res["missing"] == ["E2", "F1", "F2"] and not res["valid"]
    assert res["stage_two"]["score"] == pytest.approx((4 * full["stage_two"]["score"] + 0.0) / 5)  # F: NaN, skipped


def test_missing_start_point_makes_the_group_uniform():
    starts = {k: v for k, v in STARTS.items() if k != "A2"}
    res = two_stage_scores(ROWS, ENDPOINTS, starts, MAPPINGS)
    assert res["weights"]["A1"] == res["weights"]["A2"] == 0.5
    assert res["missing_points"] == ["A2"] and not res["valid"]


def test_pair_comfort_is_shared_and_rescored():
    rows = {"A": _row(0.0, ec=0.0), "B": _row(1.0, ec=float("nan"))}  # B was scored without a previous frame
    out = share_pair_comfort(rows, [TwoStageMapping("A", "B", ())])
    assert out["B"]["ec"] == 0.0
    assert out["B"]["score"] == pytest.approx(14 / 16)  # (5 EP + 5 TTC + 2 LK + 2 HC + 2 x 0 EC) / 16
    assert math.isnan(rows["B"]["ec"])  # inputs are not modified
