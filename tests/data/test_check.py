"""``python -m united.data.check``: summary and PNG through the experiment configs, on the NAVSIM fixture (official
layouts) and a tiny synthetic world."""

import pickle

import cv2

from tests.fixtures import navsim_fixture as fx
from united.data.check import check, main


def test_navsim_experiment_summary_and_png(tmp_path, capsys):
    data = fx.write_navsim(tmp_path / "navsim")
    overrides = [
        "+experiment=navsim_v1",
        f"data.source.root={data['root']}",
        f"data.source.maps_root={data['maps']}",
        "data.source.split_logs={train: mini, test: mini}",
    ]
    summary = check(overrides, frames=5, out=str(tmp_path / "check.png"))
    text = capsys.readouterr().out
    assert summary.frames == 5 and not summary.bad and summary.with_map == summary.with_route == 5
    assert summary.classes == {"car": 5, "pedestrian": 5, "barrier": 5}
    assert summary.speed_limited == 25 and summary.centerlines == 30  # lane 4 has no speed limit
    assert summary.route_roadblocks == 15 and "speed limits: 25/30 centrelines, 8.9-13.4 m/s" in text
    image = cv2.imread(str(tmp_path / "check.png"))
    assert image is not None and image.shape[0] > 300


def test_bad_frames_are_counted_and_named(tmp_path, capsys):
    data = fx.write_navsim(tmp_path / "navsim", with_map=False)
    frames = pickle.loads(data["log"].read_bytes())
    frames[1]["anns"]["gt_names"] = frames[1]["anns"]["gt_names"].copy()
    frames[1]["anns"]["gt_names"][0] = "ufo"
    data["log"].write_bytes(pickle.dumps(frames))
    main(
        [
            "+experiment=navsim_v1",
            f"data.source.root={data['root']}",
            "data.source.maps_root=null",
            "data.source.split_logs={train: mini, test: mini}",
            "data.skip_bad_frames=true",
            "--frames",
            "3",
            "--out",
            str(tmp_path / "c.png"),
        ]
    )
    text = capsys.readouterr().out
    assert "skipped at indexing" in text and "map: 0/3 frames" in text


def test_tiny_synthetic_world(tmp_path, capsys):
    overrides = [
        f"paths.data_dir={tmp_path}",
        "data.prepare.scenes=3",
        "data.prepare.frames=4",
        "data.image_hw=[32,64]",
        "data.prepare.workers=1",
    ]
    summary = check(overrides, frames=3, split="train", out=str(tmp_path / "syn.png"))
    assert summary.frames == 3 and summary.with_route == 3 and sum(summary.classes.values()) > 0
    assert summary.speed_limited == summary.centerlines > 0 and summary.route_roadblocks >= 3  # every lane has both
    assert 8.3 <= min(summary.speed_range) and max(summary.speed_range) <= 13.9  # the roads' 30-50 km/h
    assert (tmp_path / "syn.png").is_file() and "route: 3/3 frames" in capsys.readouterr().out
