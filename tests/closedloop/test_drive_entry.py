"""``python -m united.drive`` end to end (Hydra config, route set, records, metrics.json, one GIF)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import compose_cfg
from united.drive import drive
from united.metrics.bench2drive import load_records


def test_drive_expert_writes_records_metrics_and_one_video(tmp_path):
    out = tmp_path / "run"
    cfg = compose_cfg("drive", ["agent=expert", "routes.n=2", "routes.length=30"], out)
    metrics = drive(cfg)
    assert metrics["closedloop/routes"] == 2 and metrics["closedloop/DS"] > 90
    assert json.loads((out / "metrics.json").read_text())["closedloop/DS"] == pytest.approx(metrics["closedloop/DS"])
    assert len(load_records(out / "results.json")) == 2
    videos = list((out / "videos").iterdir())  # video_routes: 1 (the first route's)
    assert [v.name for v in videos] == ["RouteScenario_20_rep0.gif"] and videos[0].stat().st_size > 0


def test_drive_refuses_an_unknown_agent_and_an_unknown_ego_status(tmp_path):
    with pytest.raises(ValueError, match="agent='pdm'"):
        drive(compose_cfg("drive", ["agent=pdm"], tmp_path / "a"))
    with pytest.raises(ValueError, match="ego_status='logged'"):
        drive(
            compose_cfg(
                "drive", ["agent=expert", "routes.n=1", "routes.length=20", "ego_status=logged"], tmp_path / "b"
            )
        )
