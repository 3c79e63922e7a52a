import json
import math

import pytest

from united.metrics.bench2drive import (
    ABILITIES,
    bench2drive_scores,
    junction_completion,
    load_records,
    load_route_types,
    route_score,
)

EMPTY = {
    k: []
    for k in (
        "collisions_layout",
        "collisions_pedestrian",
        "collisions_vehicle",
        "red_light",
        "stop_infraction",
        "outside_route_lanes",
        "min_speed_infractions",
        "yield_emergency_vehicle_infractions",
        "scenario_timeouts",
        "route_dev",
        "vehicle_blocked",
        "route_timeout",
    )
}


def _record(rid, status, completion, rep=0, **infractions):
    return {
        "route_id": f"RouteScenario_{rid}_rep{rep}",
        "status": status,
        "infractions": {**EMPTY, **infractions},
        "scores": {"score_route": completion, "score_penalty": 1.0, "score_composed": 0.0},
    }


@pytest.fixture
def records_file(tmp_path):
    records = [
        _record(1, "Perfect", 100.0),
        _record(2, "Completed", 100.0, collisions_vehicle=["hit"], red_light=["ran"]),  # 100 * 0.6 * 0.7
        _record(3, "Failed - Agent got blocked", 50.0, min_speed_infractions=["slow"]),
        _record(
            4,
            "Completed",
            100.0,
            min_speed_infractions=["slow"],
            outside_route_lanes=["Agent went outside its route lanes for about 12.5% of the route"],
        ),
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
    assert math.isnan(res["abilities"]["Overtaking"]) and math.isnan(res["abilities"]["mean"])  # no such routes


def test_non_leaderboard_file_is_rejected(tmp_path):
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="x.json"):
        load_records(tmp_path / "x.json")


def test_official_ability_lists():
    assert [len(ABILITIES[k]) for k in ("Overtaking", "Merging", "Emergency_Brake", "Give_Way")] == [9, 16, 12, 2]
    assert len(ABILITIES["Traffic_Signs"]) == 24 and len(set(ABILITIES["Traffic_Signs"])) == 19  # with duplicates
    overlap = {a for a in ABILITIES if a != "Traffic_Signs" and set(ABILITIES[a]) & set(ABILITIES["Traffic_Signs"])}
    assert overlap == {"Merging", "Emergency_Brake"}
    assert junction_completion(11, 100) == pytest.approx(0.2)  # 12th waypoint is the first junction one, + 8


# Routes (first <scenario> type decides) -> abilities:
#   101 ParkedObstacle, 102 Accident, 103 ConstructionObstacle: Overtaking
#   201 HighwayExit: Merging; 202 SignalizedJunctionLeftTurn: Merging + Traffic_Signs
#   301 ControlLoss: Emergency_Brake; 302 PedestrianCrossing, 303 OppositeVehicleRunningRedLight: EB + TS
#   401 InvadingTurn, 402 YieldToEmergencyVehicle: Give_Way
#   501 T_Junction, 502 VanillaNonSignalizedTurnEncounterStopsign, 503 (no record) ...RedLight: Traffic_Signs
ROUTES = {
    "101": ["ParkedObstacle", "Accident"],
    "102": ["Accident"],
    "103": ["ConstructionObstacle"],
    "201": ["HighwayExit"],
    "202": ["SignalizedJunctionLeftTurn"],
    "301": ["ControlLoss"],
    "302": ["PedestrianCrossing"],
    "303": ["OppositeVehicleRunningRedLight"],
    "401": ["InvadingTurn"],
    "402": ["YieldToEmergencyVehicle"],
    "501": ["T_Junction"],
    "502": ["VanillaNonSignalizedTurnEncounterStopsign"],
    "503": ["VanillaSignalizedTurnEncounterRedLight"],
}
FRACTIONS = {"202": 0.5, "302": 0.4, "303": 0.9, "501": 0.2, "502": 0.5, "503": 0.3}


@pytest.fixture
def ability_case(tmp_path):
    xml = ["<routes>"]
    for rid, types in ROUTES.items():
        scenarios = "".join(
            f'<scenario name="{t}_1" type="{t}"><trigger_point x="0" y="0" z="0" yaw="0"/></scenario>' for t in types
        )
        xml.append(
            f'<route id="{rid}" town="Town12"><waypoints><position x="0" y="0" z="0"/></waypoints>'
            f"<scenarios>{scenarios}</scenarios><weathers/></route>"
        )
    xml.append("</routes>")
    (tmp_path / "routes.xml").write_text("\n".join(xml))
    records = [
        _record(101, "Perfect", 100.0),
        _record(101, "Failed - Agent timed out", 10.0, rep=1),  # a second record of 101: only the first counts
        _record(102, "Failed - Agent got blocked", 40.0, vehicle_blocked=["blocked"]),
        _record(103, "Perfect", 100.0),
        _record(201, "Completed", 100.0, min_speed_infractions=["slow"]),  # min speed alone: success
        _record(202, "Completed", 100.0, collisions_vehicle=["hit"]),  # fail, past the junction (1.0 > 0.5): credit
        _record(301, "Perfect", 100.0),
        _record(302, "Failed - Agent got blocked", 30.0),  # fail, 0.3 < 0.4: no credit
        _record(303, "Completed", 100.0, stop_infraction=["ran the stop"]),  # fail, stop infraction: no credit
        _record(401, "Perfect", 100.0),
        _record(402, "Completed", 100.0, yield_emergency_vehicle_infractions=["no"]),  # fail
        _record(501, "Perfect", 100.0),  # success and credit
        _record(502, "Failed - Agent timed out", 80.0, scenario_timeouts=["t"]),  # fail, 0.8 > 0.5: credit
        _record(999, "Perfect", 100.0),  # not in the route file: ignored by the abilities
    ]
    (tmp_path / "results.json").write_text(json.dumps({"_checkpoint": {"records": records}}))
    return load_records(tmp_path / "results.json"), load_route_types(tmp_path / "routes.xml")


def test_ability_rates_as_ability_benchmark(ability_case):
    records, route_types = ability_case
    assert route_types["101"] == "ParkedObstacle"  # the first scenario of the route
    res = bench2drive_scores(records, route_types, junction_fraction=FRACTIONS)
    rates = res["abilities"]
    assert rates["Overtaking"] == pytest.approx(100 * 2 / 3)  # 101, 103 of 101..103
    assert rates["Merging"] == pytest.approx(50.0)  # 201 of 201, 202
    assert rates["Emergency_Brake"] == pytest.approx(100 / 3)  # 301 of 301..303
    assert rates["Give_Way"] == pytest.approx(50.0)
    # official counts: successes 1 (501) + credits 3 (202, 501, 502) over 5 + 5 route entries (503 crashed)
    assert rates["Traffic_Signs"] == pytest.approx(100 * 4 / 10)
    assert rates["mean"] == pytest.approx((200 / 3 + 50 + 100 / 3 + 50 + 40) / 5)  # = 48
    assert res["crashed"] == [("VanillaSignalizedTurnEncounterRedLight", "503")]
    assert res["ability_routes"] == {
        "Overtaking": 3,
        "Merging": 2,
        "Emergency_Brake": 3,
        "Give_Way": 2,
        "Traffic_Signs": 5,
    }
    assert res["notes"] == [] and res["traffic_signs_without_junction_credit"] == []


def test_traffic_signs_without_junction_fraction_is_flagged(ability_case):
    records, route_types = ability_case
    res = bench2drive_scores(records, route_types)
    assert res["abilities"]["Traffic_Signs"] == pytest.approx(100 * 1 / 5)  # success flags only
    assert res["traffic_signs_without_junction_credit"] == ["202", "302", "303", "501", "502"]
    assert "CARLA" in res["notes"][0]
    partial = bench2drive_scores(records, route_types, junction_fraction={"202": 0.5})
    assert partial["abilities"]["Traffic_Signs"] == pytest.approx(100 * (0.5 + 0 + 0 + 1 + 0) / 5)
    assert partial["traffic_signs_without_junction_credit"] == ["302", "303", "501", "502"]
