import json

import pytest

from united.metrics.bench2drive import bench2drive_scores, load_records, route_score

EMPTY = {k: [] for k in ("collisions_layout", "collisions_pedestrian", "collisions_vehicle", "red_light",
                         "stop_infraction", "outside_route_lanes", "min_speed_infractions",
                         "yield_emergency_vehicle_infractions", "scenario_timeouts", "route_dev", "vehicle_blocked",
                         "route_timeout")}


def _record(rid, status, completion, **infractions):
    return {"route_id": f"RouteScenario_{rid}_rep0", "status": status, "infractions": {**EMPTY, **infractions},
            "scores": {"score_route": completion, "score_penalty": 1.0, "score_composed": 0.0}}


@pytest.fixture
def records_file(tmp_path):
    records = [
        _record(1, "Perfect", 100.0),
        _record(2, "Completed", 100.0, collisions_vehicle=["hit"], red_light=["ran"]),  # 100 * 0.6 * 0.7
        _record(3, "Failed - Agent got blocked", 50.0, min_speed_infractions=["slow"]),
        _record(4, "Completed", 100.0, min_speed_infractions=["slow"],
                outside_route_lanes=["Agent went outside its route lanes for about 12.5% of the route"]),
    ]
    path = tmp_path / "merged.json"
    path.write_text(json.dumps({"_checkpoint": {"records": records}}))
    return path


def test_route_scores_and_ds_sr(records_file):
    records = load_records(records_file)
    assert [route_score(r) for r in records] == pytest.approx([100.0, 42.0, 50.0, 87.5])
    res = bench2drive_scores(records, route_types={"1": "InvadingTurn", "2": "YieldToEmergencyVehicle"})
    assert res["DS"] == pytest.approx((100 + 42 + 50 + 87.5) / 220)  # missing routes count 0
    assert res["SR"] == pytest.approx(100 * 1 / 220)  # route 1; route 4 left its lanes (min-speed alone would pass)
    assert res["abilities"]["Give_Way"] == pytest.approx(50.0)


def test_non_leaderboard_file_is_rejected(tmp_path):
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="x.json"):
        load_records(tmp_path / "x.json")
