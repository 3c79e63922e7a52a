import numpy as np
import pytest

from tests.fixtures.nuscenes_fixture import (
    build_samples,
    devkit_detection,
    ego_frame_gt,
    noisy_boxes,
    write_boxes,
    write_results,
)
from united.data.schema import AGENT_CLASSES
from united.metrics.detection import ATTRIBUTES, BoxSet, nuscenes_detection, predicted_attributes

CAR, PED = AGENT_CLASSES.index("car"), AGENT_CLASSES.index("pedestrian")


def _perfect(gts: list[BoxSet]) -> list[BoxSet]:
    return [BoxSet(g.boxes, g.velocity, g.labels, scores=np.linspace(0.9, 0.5, len(g))) for g in gts]


def test_equals_devkit_detection_eval(tmp_path):
    from nuscenes import NuScenes

    samples = build_samples(seed=0)
    write_boxes(tmp_path, samples)
    gts = ego_frame_gt(samples)
    preds = noisy_boxes(gts, seed=0)
    write_results(tmp_path / "results.json", samples, preds)
    nusc = NuScenes("v1.0-mini", str(tmp_path), verbose=False)
    official = devkit_detection(nusc, tmp_path / "results.json", tmp_path / "out")
    ours = nuscenes_detection(preds, gts)
    assert 0.05 < ours["mAP"] < 0.95  # a non-trivial case
    assert ours["mAP"] == pytest.approx(official["mean_ap"], abs=1e-6)
    assert ours["NDS"] == pytest.approx(official["nd_score"], abs=1e-6)
    for name in AGENT_CLASSES:
        for th, ap in ours["ap"][name].items():
            assert ap == pytest.approx(official["label_aps"][name][th], abs=1e-6), (name, th)
    for m, err in ours["tp_errors"].items():
        assert err == pytest.approx(official["tp_errors"][m], abs=1e-6, nan_ok=True), m
    assert 0.05 < ours["tp_errors"]["attr_err"] < 0.95  # GT attributes scored against the rule's, not NaN
    for name in AGENT_CLASSES:
        assert ours["label_tp_errors"][name]["attr_err"] == pytest.approx(
            official["label_tp_errors"][name]["attr_err"], abs=1e-6, nan_ok=True
        ), name


def test_predicted_attributes_follow_the_submission_rule():
    """mmdet3d / BEVFormer: the class's moving attribute above 0.2 m/s, else its stopped one; none for cones."""
    names = ["car", "car", "bus", "bus", "pedestrian", "pedestrian", "bicycle", "motorcycle", "traffic_cone"]
    speed = [0.1, 0.3, 0.0, 5.0, 0.2, 1.0, 0.0, 3.0, 2.0]
    got = predicted_attributes([AGENT_CLASSES.index(n) for n in names], np.c_[np.zeros(9), speed])
    assert [ATTRIBUTES[i] if i >= 0 else "" for i in got] == [
        "vehicle.parked",
        "vehicle.moving",
        "vehicle.stopped",
        "vehicle.moving",
        "pedestrian.standing",
        "pedestrian.moving",
        "cycle.without_rider",
        "cycle.with_rider",
        "",
    ]


def test_attribute_error_counts_mismatches_and_skips_gt_without_attribute():
    parked = ATTRIBUTES.index("vehicle.parked")
    gt = [
        BoxSet(
            [[10, 0, 0, 4, 2, 1.5, 0.0], [20, 0, 0, 4, 2, 1.5, 0.0]],
            [[0, 0]] * 2,
            [CAR, CAR],
            attributes=[parked, parked],
        )
    ]
    pred = [BoxSet(gt[0].boxes, [[0, 0]] * 2, [CAR, CAR], scores=[0.9, 0.8])]  # still: the rule says parked
    aae = lambda: nuscenes_detection(pred, gt)["label_tp_errors"]["car"]["attr_err"]  # noqa: E731
    assert aae() == 0.0
    gt[0].attributes[1] = ATTRIBUTES.index("vehicle.stopped")  # waiting, not parked: the rule is wrong there
    assert 0.0 < aae() < 1.0
    gt[0].attributes[:] = -1
    assert aae() == 1.0  # every attr_acc NaN: the devkit's 1


def test_perfect_predictions_give_map_one_for_present_classes():
    gts = [
        BoxSet([[5, 0, 0, 4, 2, 1.5, 0.1], [0, 8, 0, 0.7, 0.7, 1.8, 1.0]], [[1, 0], [0, 1]], [CAR, PED])
        for _ in range(3)
    ]
    res = nuscenes_detection(_perfect(gts), gts)
    assert res["ap"]["car"] == pytest.approx({0.5: 1.0, 1.0: 1.0, 2.0: 1.0, 4.0: 1.0})
    assert res["mAP"] == pytest.approx(0.2)  # 2 of 10 classes present, absent ones count 0
    # TP scores: trans/scale 1-8/10, orient 1-7/9 (cone NaN), vel 1-6/8 (cone, barrier NaN), attr 0 (no attributes)
    expected = (5 * 0.2 + 0.2 + 0.2 + 2 / 9 + 0.25 + 0.0) / 10
    assert res["NDS"] == pytest.approx(expected)


def test_box_shifted_by_1p5m_counts_at_2_and_4_m_only():
    gt = [BoxSet([[10, 0, 0, 4, 2, 1.5, 0.0]], [[0, 0]], [CAR])]
    pred = [BoxSet([[11.5, 0, 0, 4, 2, 1.5, 0.0]], [[0, 0]], [CAR], scores=[0.8])]
    ap = nuscenes_detection(pred, gt)["ap"]["car"]
    assert ap == pytest.approx({0.5: 0.0, 1.0: 0.0, 2.0: 1.0, 4.0: 1.0})
    assert nuscenes_detection(pred, gt)["label_tp_errors"]["car"]["trans_err"] == pytest.approx(1.5)


def test_class_range_drops_far_boxes():
    gt = [BoxSet([[10, 0, 0, 4, 2, 1.5, 0.0], [45, 0, 0, 0.7, 0.7, 1.8, 0.0]], [[0, 0]] * 2, [CAR, PED])]
    pred = [BoxSet([[10, 0, 0, 4, 2, 1.5, 0.0]], [[0, 0]], [CAR], scores=[0.8])]
    res = nuscenes_detection(pred, gt)  # the pedestrian at 45 m is beyond its 40 m range: not a miss
    assert res["ap"]["pedestrian"][2.0] == 0.0 and res["ap"]["car"][2.0] == pytest.approx(1.0)
    assert res["label_tp_errors"]["pedestrian"]["trans_err"] == 1.0


def test_bad_labels_are_rejected():
    with pytest.raises(ValueError, match="labels"):
        BoxSet([[0, 0, 0, 1, 1, 1, 0]], [[0, 0]], [10])


def test_torchmetrics_wrapper_equals_functional_and_drops_duplicates():
    import torch

    from united.metrics.collection import DetectionMAP

    torch.manual_seed(0)
    gts = [
        BoxSet(
            [[5, 0, 0, 4, 2, 1.5, 0.1], [0, 8, 0, 0.7, 0.7, 1.8, 1.0]],
            [[1, 0], [0, 1]],
            [CAR, PED],
            attributes=[ATTRIBUTES.index("vehicle.moving"), ATTRIBUTES.index(a)],
        )
        for a in ("pedestrian.moving", "pedestrian.standing")
    ]
    preds = noisy_boxes(gts, seed=2)
    pad = lambda arrs, w: torch.stack(
        [
            torch.nn.functional.pad(
                torch.as_tensor(a, dtype=torch.float64),  # noqa: E731
                (0, 0, 0, 8 - len(a)),
            )
            for a in arrs
        ]
    )

    def batch(idx):
        return {
            "sample_index": torch.tensor(idx),
            "gt_boxes": pad([gts[i].boxes for i in idx], 7),
            "gt_velocity": pad([gts[i].velocity for i in idx], 2),
            "gt_labels": pad([gts[i].labels[:, None] for i in idx], 1)[..., 0].long(),
            "gt_attributes": pad([gts[i].attributes[:, None] for i in idx], 1)[..., 0].long(),
            "gt_agent_mask": torch.arange(8)[None] < torch.tensor([len(gts[i]) for i in idx])[:, None],
        }

    def pred(idx):
        return {
            "boxes": pad([preds[i].boxes for i in idx], 7),
            "velocity": pad([preds[i].velocity for i in idx], 2),
            "labels": pad([preds[i].labels[:, None] for i in idx], 1)[..., 0].long(),
            "scores": pad([preds[i].scores[:, None] for i in idx], 1)[..., 0],
            "mask": torch.arange(8)[None] < torch.tensor([len(preds[i]) for i in idx])[:, None],
        }

    metric = DetectionMAP()
    metric.update(pred([0, 1]), batch([0, 1]))
    metric.update(pred([1]), batch([1]))  # a padded duplicate of sample 1
    expected = nuscenes_detection(preds, gts)
    out = metric.compute()
    assert float(out["mAP"]) == pytest.approx(expected["mAP"]) and float(out["NDS"]) == pytest.approx(expected["NDS"])
    assert expected["tp_errors"]["attr_err"] < 1.0  # the GT attributes reached the metric
