import numpy as np
import pytest

from tests.fixtures.nuscenes_fixture import build_samples, ego_frame_gt, noisy_boxes, write_boxes, write_results
from united.data.schema import AGENT_CLASSES
from united.metrics.detection import BoxSet
from united.metrics.tracking import CenterPointTracker, TrackFrame, nuscenes_tracking

CAR, PED = AGENT_CLASSES.index("car"), AGENT_CLASSES.index("pedestrian")


def _track(samples, dets: list[BoxSet]) -> list[BoxSet]:
    tracker, out, scene = CenterPointTracker(), [], None
    for s, d in zip(samples, dets):
        if s.scene != scene:
            tracker.reset()
            scene = s.scene
        out.append(tracker.update(d, s.ego2global, s.timestamp * 1e-6))
    return out


def _frames(samples, preds, gts):
    return [TrackFrame(s.scene, s.timestamp * 1e-6, s.ego2global, p, g) for s, p, g in zip(samples, preds, gts)]


def test_equals_devkit_tracking_eval(tmp_path):
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.tracking.evaluate import TrackingEval

    samples = build_samples(seed=3, labels=[0, 0, 0, 5, 5, 5, 1, 7])
    write_boxes(tmp_path, samples)
    gts = ego_frame_gt(samples)
    dets = noisy_boxes(
        gts,
        seed=1,
        drop=0.1,
        xy_sigma=0.6,
        size_jitter=0.0,
        yaw_sigma=0.0,
        vel_sigma=0.0,
        n_fp=1,
        fp_labels=(CAR,),
        fp_range=20.0,
        score_range=(0.2, 1.0),
    )
    preds = _track(samples, dets)
    write_results(tmp_path / "tracks.json", samples, preds, tracking=True)
    official = TrackingEval(
        config_factory("tracking_nips_2019"),
        str(tmp_path / "tracks.json"),
        "tiny_val",
        str(tmp_path / "out"),
        "v1.0-mini",
        str(tmp_path),
        verbose=False,
    ).main(render_curves=False)
    ours = nuscenes_tracking(_frames(samples, preds, gts))
    assert 0.0 < ours["AMOTA"] < 1.0
    assert ours["AMOTA"] == pytest.approx(official["amota"], abs=1e-6)
    assert ours["AMOTP"] == pytest.approx(official["amotp"], abs=1e-6)
    for name, v in ours["label_amota"].items():
        assert v == pytest.approx(official["label_metrics"]["amota"][name], abs=1e-6, nan_ok=True), name


def test_perfect_tracks_give_amota_one():
    samples = build_samples(seed=0)
    gts = ego_frame_gt(samples)
    preds = [BoxSet(g.boxes, g.velocity, g.labels, scores=np.full(len(g), 0.9), track_ids=g.track_ids) for g in gts]
    res = nuscenes_tracking(_frames(samples, preds, gts))
    assert res["AMOTA"] == pytest.approx(1.0) and res["AMOTP"] == pytest.approx(0.0)
    assert np.isnan(res["label_amota"]["bus"])  # no GT bus: skipped, not zero


def test_id_switch_lowers_amota():
    samples = build_samples(seed=0)
    gts = ego_frame_gt(samples)
    preds = [BoxSet(g.boxes, g.velocity, g.labels, scores=np.full(len(g), 0.9), track_ids=g.track_ids) for g in gts]
    preds[2].track_ids = preds[2].track_ids.copy()
    preds[2].track_ids[0] = "swapped"  # the first car of scene 0 changes id at its last frame
    assert nuscenes_tracking(_frames(samples, preds, gts))["label_amota"]["car"] < 1.0


def test_tracker_keeps_ids_of_moving_objects_and_expires_lost_tracks():
    tracker = CenterPointTracker(max_age=2)
    ego = np.eye(4)

    def frame(xs, labels):
        n = len(xs)
        return BoxSet(
            np.column_stack([xs, np.zeros((n, 2)), np.tile([4.0, 2, 1.5], (n, 1)), np.zeros(n)]),
            np.tile([[2.0, 0.0]], (n, 1)),
            labels,
            scores=np.linspace(0.9, 0.5, n),
        )

    a = tracker.update(frame([0.0, 10.0], [CAR, PED]), ego, 0.0).track_ids
    b = tracker.update(frame([11.0, 1.0], [PED, CAR]), ego, 0.5).track_ids  # both moved 1 m at 2 m/s
    assert b[0] == a[1] and b[1] == a[0]
    tracker.update(frame([], []), ego, 1.0)  # car and pedestrian missed once: coast
    c = tracker.update(frame([2.0], [CAR]), ego, 1.5).track_ids
    assert c[0] == a[0]
    tracker.update(frame([], []), ego, 2.0)
    tracker.update(frame([], []), ego, 2.5)  # missed twice: expired
    assert tracker.update(frame([4.0], [CAR]), ego, 3.0).track_ids[0] not in (a[0], a[1])
