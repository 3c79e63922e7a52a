"""DetectionMAP's class averaging: the devkit's ten classes, or only the classes the evaluated split has."""

import pytest
import torch

from united.data.schema import AGENT_CLASSES
from united.metrics.collection import DetectionMAP, class_mean_scores
from united.metrics.detection import BoxSet, nuscenes_detection

CAR, PED = AGENT_CLASSES.index("car"), AGENT_CLASSES.index("pedestrian")


def two_class_frame() -> tuple[dict, dict]:
    """One frame with a car and a pedestrian, predicted exactly (the synthetic world lacks most of the 10 classes)."""
    boxes = torch.tensor([[[10.0, 2.0, 0.8, 4.6, 1.9, 1.6, 0.3], [6.0, -4.0, 0.9, 0.6, 0.6, 1.75, 1.0]]])
    velocity = torch.tensor([[[3.0, 0.0], [0.0, 1.0]]])
    labels = torch.tensor([[CAR, PED]])
    pred = {
        "boxes": boxes,
        "velocity": velocity,
        "labels": labels,
        "scores": torch.tensor([[0.9, 0.8]]),
        "mask": torch.ones(1, 2, dtype=torch.bool),
    }
    batch = {
        "sample_index": torch.tensor([0]),
        "gt_boxes": boxes,
        "gt_velocity": velocity,
        "gt_labels": labels,
        "gt_agent_mask": torch.ones(1, 2, dtype=torch.bool),
    }
    return pred, batch


def score(classes: str) -> dict:
    metric = DetectionMAP(classes=classes)
    metric.update(*two_class_frame())
    return {k: float(v) for k, v in metric.compute().items()}


def test_perfect_detections_of_two_classes_score_one_over_present_classes_and_a_fifth_over_all():
    assert score("present")["mAP"] == pytest.approx(1.0)
    assert score("all")["mAP"] == pytest.approx(0.2)  # the devkit: eight classes without GT count AP 0
    # NDS: mAP 1 and zero TP errors but AAE = 1 (no GT attributes): (5 * 1 + 4) / 10
    assert score("present")["NDS"] == pytest.approx(0.9) and score("all")["NDS"] < 0.6


def test_class_mean_over_every_class_is_the_devkit_result():
    pred, batch = two_class_frame()
    res = nuscenes_detection(
        [
            BoxSet(
                pred["boxes"][0],
                pred["velocity"][0],
                pred["labels"][0],
                pred["scores"][0] - 0.5 * torch.tensor([0.0, 1.0]),
            )
        ],
        [BoxSet(batch["gt_boxes"][0] + 0.3, batch["gt_velocity"][0], batch["gt_labels"][0])],
    )
    assert class_mean_scores(res, list(AGENT_CLASSES)) == pytest.approx({"mAP": res["mAP"], "NDS": res["NDS"]})


def test_unknown_class_mode_is_refused():
    with pytest.raises(ValueError, match="classes='some'"):
        DetectionMAP(classes="some")
