import numpy as np
import pytest

from united.metrics.map_ap import average_precision_area, chamfer_map_ap, chamfer_matrix


def _line(y: float) -> np.ndarray:
    return np.stack([np.linspace(-10, 10, 20), np.full(20, y)], -1)


def test_chamfer_of_parallel_shift_is_the_shift():
    assert chamfer_matrix(_line(0)[None], _line(0.7)[None])[0, 0] == pytest.approx(0.7)


@pytest.mark.parametrize("shift, expected", [(0.3, [1, 1, 1]), (0.8, [0, 1, 1]), (1.2, [0, 0, 1]), (2.0, [0, 0, 0])])
def test_shifted_polylines_match_only_above_their_shift(shift, expected):
    gts = [{"lines": np.stack([_line(0), _line(5)]), "labels": np.array([0, 2])}]
    preds = [
        {
            "lines": np.stack([_line(shift), _line(5 + shift)]),
            "labels": np.array([0, 2]),
            "scores": np.array([0.9, 0.8]),
        }
    ]
    res = chamfer_map_ap(preds, gts)
    assert [res["ap"]["lane_divider"][t] for t in (0.5, 1.0, 1.5)] == pytest.approx(expected)
    assert res["ap"]["ped_crossing"] is None  # no GT: excluded from the mean
    assert res["mAP"] == pytest.approx(np.mean(expected))


def test_duplicate_prediction_is_a_false_positive():
    gts = [{"lines": _line(0)[None], "labels": np.array([0])}]
    preds = [{"lines": np.stack([_line(0.1), _line(0.2)]), "labels": np.array([0, 0]), "scores": np.array([0.9, 0.95])}]
    assert chamfer_map_ap(preds, gts)["ap"]["lane_divider"][0.5] == pytest.approx(1.0)  # TP first, FP after full recall
    assert average_precision_area(np.array([False, True]), 1) == pytest.approx(0.5)


def test_missing_scores_are_rejected():
    with pytest.raises(ValueError, match="scores"):
        chamfer_map_ap(
            [{"lines": _line(0)[None], "labels": np.array([0])}], [{"lines": _line(0)[None], "labels": np.array([0])}]
        )
