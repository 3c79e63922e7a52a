"""Bench2Drive closed-loop scores from leaderboard records (``_checkpoint.records[*]``), without CARLA.

Route score = completion % x product of per-event infraction factors (statistics_manager.py); DS = sum of route
scores / 220 (missing routes count 0); SR and per-ability success rates as tools/merge_route_json.py and
tools/ability_benchmark.py. Not reproduced: the Traffic_Signs junction partial credit (needs CARLA's route planner).
"""

from __future__ import annotations

import json
from pathlib import Path

N_ROUTES = 220
PENALTY: dict[str, float] = {  # infraction key -> factor per event
    "collisions_pedestrian": 0.5, "collisions_vehicle": 0.6, "collisions_layout": 0.65, "red_light": 0.7,
    "stop_infraction": 0.8, "scenario_timeouts": 0.7, "yield_emergency_vehicle_infractions": 0.7,
}
GIVE_WAY_TYPES: tuple[str, ...] = ("InvadingTurn", "YieldToEmergencyVehicle")


def load_records(path: str | Path) -> list[dict]:
    """Records of an official leaderboard JSON."""
    try:
        return json.loads(Path(path).read_text())["_checkpoint"]["records"]
    except KeyError as err:
        raise ValueError(f"{path}: not a leaderboard results file (missing {err})") from None


def outside_lanes_pct(messages: list[str]) -> float:
    """Percentage in the OUTSIDE_ROUTE_LANES message ('... 12.34% of the route ...'); 0 when absent."""
    for m in messages:
        for word in m.split():
            if word.endswith("%"):
                return float(word.rstrip("%"))
    return 0.0


def route_score(record: dict) -> float:
    """completion % x infraction factors (0..100), recomputed from the record."""
    inf = record["infractions"]
    penalty = 1.0
    for key, factor in PENALTY.items():
        penalty *= factor ** len(inf.get(key, []))
    penalty *= 1 - outside_lanes_pct(inf.get("outside_route_lanes", [])) / 100
    return max(record["scores"]["score_route"] * penalty, 0.0)


def is_success(record: dict) -> bool:
    """Completed or Perfect, and no infraction except minimum-speed ones."""
    clean = all(not v for k, v in record["infractions"].items() if k != "min_speed_infractions")
    return record["status"] in ("Completed", "Perfect") and clean


def route_id(record: dict) -> str:
    """'RouteScenario_<id>_rep<k>' -> '<id>'."""
    return record["route_id"].split("_")[1]


def bench2drive_scores(records: list[dict], route_types: dict[str, str] | None = None,
                       abilities: dict[str, list[str]] | None = None, n_routes: int = N_ROUTES) -> dict:
    """DS and SR (in %), plus success rate per ability when ``route_types`` (route id -> scenario type) is given.

    ``abilities`` maps an ability to its scenario types (the lists of tools/ability_benchmark.py); by default
    only Give_Way, whose two types the reference names."""
    ds = sum(route_score(r) for r in records) / n_routes  # route scores are already in 0..100
    out = {"DS": ds, "SR": 100 * sum(map(is_success, records)) / n_routes, "n_records": len(records)}
    if route_types is not None:
        abilities = abilities or {"Give_Way": list(GIVE_WAY_TYPES)}
        rates = {}
        for name, types in abilities.items():
            rs = [r for r in records if route_types.get(route_id(r)) in types]
            rates[name] = 100 * sum(map(is_success, rs)) / len(rs) if rs else float("nan")
        out["abilities"] = rates
    return out
