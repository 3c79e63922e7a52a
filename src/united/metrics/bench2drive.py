"""Bench2Drive closed-loop scores from leaderboard records (``_checkpoint.records[*]``), without CARLA.

Route score = completion % x product of per-event infraction factors (statistics_manager.py); DS = sum of route
scores / 220 (missing routes count 0); SR as tools/merge_route_json.py; the multi-ability success rates as
tools/ability_benchmark.py (``ABILITIES`` below, scenario type of a route = the ``type`` of the first
``<scenario>`` of its ``<route>`` in the route XML, see ``load_route_types``).

The Traffic_Signs junction partial credit needs CARLA's GlobalRoutePlanner (the route traced at 1 m through the
town's map); callers pass its outcome per route as ``junction_fraction`` (see ``junction_completion``). Without it,
Traffic_Signs is the plain success rate of its routes and the result says so in ``notes``.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

N_ROUTES = 220
PENALTY: dict[str, float] = {  # infraction key -> factor per event
    "collisions_pedestrian": 0.5,
    "collisions_vehicle": 0.6,
    "collisions_layout": 0.65,
    "red_light": 0.7,
    "stop_infraction": 0.8,
    "scenario_timeouts": 0.7,
    "yield_emergency_vehicle_infractions": 0.7,
}
# tools/ability_benchmark.py ``Ability``, as in the version whose names match the scenario classes (earlier
# versions misspelt VehicleOpensDoorTwoWays, MergerIntoSlowTraffic, ParkingCrossingPedestrian and
# VanillaNonSignalizedTurnEncounterStopsign, so those routes counted for no ability). Traffic_Signs keeps the
# official duplicates; membership is all that is used. Only Traffic_Signs overlaps Merging / Emergency_Brake.
ABILITIES: dict[str, tuple[str, ...]] = {
    "Overtaking": (
        "Accident",
        "AccidentTwoWays",
        "ConstructionObstacle",
        "ConstructionObstacleTwoWays",
        "HazardAtSideLaneTwoWays",
        "HazardAtSideLane",
        "ParkedObstacleTwoWays",
        "ParkedObstacle",
        "VehicleOpensDoorTwoWays",
    ),
    "Merging": (
        "CrossingBicycleFlow",
        "EnterActorFlow",
        "HighwayExit",
        "InterurbanActorFlow",
        "HighwayCutIn",
        "InterurbanAdvancedActorFlow",
        "MergerIntoSlowTrafficV2",
        "MergerIntoSlowTraffic",
        "NonSignalizedJunctionLeftTurn",
        "NonSignalizedJunctionRightTurn",
        "NonSignalizedJunctionLeftTurnEnterFlow",
        "ParkingExit",
        "SequentialLaneChange",
        "SignalizedJunctionLeftTurn",
        "SignalizedJunctionRightTurn",
        "SignalizedJunctionLeftTurnEnterFlow",
    ),
    "Emergency_Brake": (
        "BlockedIntersection",
        "DynamicObjectCrossing",
        "HardBreakRoute",
        "OppositeVehicleTakingPriority",
        "OppositeVehicleRunningRedLight",
        "ParkingCutIn",
        "PedestrianCrossing",
        "ParkingCrossingPedestrian",
        "StaticCutIn",
        "VehicleTurningRoute",
        "VehicleTurningRoutePedestrian",
        "ControlLoss",
    ),
    "Give_Way": ("InvadingTurn", "YieldToEmergencyVehicle"),
    "Traffic_Signs": (
        "BlockedIntersection",
        "OppositeVehicleTakingPriority",
        "OppositeVehicleRunningRedLight",
        "PedestrianCrossing",
        "VehicleTurningRoute",
        "VehicleTurningRoutePedestrian",
        "EnterActorFlow",
        "CrossingBicycleFlow",
        "NonSignalizedJunctionLeftTurn",
        "NonSignalizedJunctionRightTurn",
        "NonSignalizedJunctionLeftTurnEnterFlow",
        "OppositeVehicleTakingPriority",
        "OppositeVehicleRunningRedLight",
        "PedestrianCrossing",
        "SignalizedJunctionLeftTurn",
        "SignalizedJunctionRightTurn",
        "SignalizedJunctionLeftTurnEnterFlow",
        "T_Junction",
        "VanillaNonSignalizedTurn",
        "VanillaSignalizedTurnEncounterGreenLight",
        "VanillaSignalizedTurnEncounterRedLight",
        "VanillaNonSignalizedTurnEncounterStopsign",
        "VehicleTurningRoute",
        "VehicleTurningRoutePedestrian",
    ),
}
JUNCTION_MARGIN = 8  # waypoints past the first junction waypoint ("+8 to ensure the ego pass the trigger volume")


def load_records(path: str | Path) -> list[dict]:
    """Records of an official leaderboard JSON."""
    try:
        return json.loads(Path(path).read_text())["_checkpoint"]["records"]
    except KeyError as err:
        raise ValueError(f"{path}: not a leaderboard results file (missing {err})") from None


def load_route_types(path: str | Path) -> dict[str, str]:
    """Route id -> scenario type from a route XML (e.g. leaderboard/data/bench2drive220.xml): the ``type`` of the
    first ``<scenario>`` of each ``<route>``, as ability_benchmark.py reads it."""
    out = {}
    for route in ET.parse(path).getroot().findall("route"):
        scenario = route.find("scenarios/scenario")
        if scenario is None:
            raise ValueError(f"{path}: route {route.get('id')} has no <scenarios><scenario>")
        out[route.get("id")] = scenario.get("type")
    return out


def junction_completion(first_junction_index: int, n_waypoints: int) -> float:
    """Completion fraction a Traffic_Signs route must exceed for the junction credit: (index of the first junction
    waypoint, counted from 1, + 8) / number of waypoints of the route traced by CARLA's GlobalRoutePlanner(map, 1.0)
    between consecutive route positions. ``first_junction_index`` counts from 0 here."""
    return (first_junction_index + 1 + JUNCTION_MARGIN) / n_waypoints


def outside_lanes_pct(messages: list[str]) -> float:
    """Percentage in the OUTSIDE_ROUTE_LANES message ('... about 3.2 meters (12.34% of the completed route)' in
    atomic_criteria.py); 0 when absent."""
    for m in messages:
        for word in m.split():
            if word.endswith("%"):
                return float(word.strip("(%"))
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


def junction_credit(record: dict, fraction: float) -> bool:
    """Traffic_Signs credit: completion beyond the junction and no stop-sign or red-light infraction."""
    inf = record["infractions"]
    return (
        record["scores"]["score_route"] / 100.0 > fraction
        and not inf.get("stop_infraction")
        and not inf.get("red_light")
    )


def route_id(record: dict) -> str:
    """'RouteScenario_<id>_rep<k>' -> '<id>'."""
    return record["route_id"].split("_")[1]


def ability_scores(
    records: list[dict], route_types: dict[str, str], junction_fraction: dict[str, float] | None = None
) -> dict:
    """Success rate (%) per ability and their mean, as tools/ability_benchmark.py.

    Every route of ``route_types`` (route id -> scenario type, ``load_route_types``) is matched to the first record
    with its id; routes without one are listed in ``crashed`` and counted nowhere, records of other routes are
    ignored. A route counts for every ability that lists its type. Traffic_Signs routes are counted twice by the
    official script, once with the success flag and once with the junction credit, so their rate is the mean of
    (success + credit) / 2; a route missing from ``junction_fraction`` counts its success flag only (listed in
    ``traffic_signs_without_junction_credit``). ``mean`` = sum of the five rates / 5 (NaN if an ability has no
    route; the official script divides by zero there)."""
    fractions = junction_fraction or {}
    first: dict[str, dict] = {}
    for r in records:
        first.setdefault(route_id(r), r)
    values: dict[str, list[float]] = {name: [] for name in ABILITIES}
    crashed, uncredited = [], []
    for rid, stype in route_types.items():
        record = first.get(rid)
        if record is None:
            crashed.append((stype, rid))
            continue
        ok = float(is_success(record))
        for name, types in ABILITIES.items():
            if stype not in types:
                continue
            if name != "Traffic_Signs":
                values[name].append(ok)
            elif rid in fractions:
                values[name].append((ok + junction_credit(record, fractions[rid])) / 2)
            else:
                values[name].append(ok)
                uncredited.append(rid)
    rates = {name: 100 * math.fsum(v) / len(v) if v else float("nan") for name, v in values.items()}
    rates["mean"] = math.fsum(rates.values()) / len(ABILITIES)
    out = {
        "abilities": rates,
        "ability_routes": {n: len(v) for n, v in values.items()},
        "crashed": crashed,
        "traffic_signs_without_junction_credit": uncredited,
        "notes": [],
    }
    if uncredited:
        out["notes"].append(
            f"Traffic_Signs: no junction fraction for {len(uncredited)} of "
            f"{len(values['Traffic_Signs'])} routes (needs CARLA's route planner); those count "
            "their success only, so Traffic_Signs and mean are not the official values"
        )
    return out


def bench2drive_scores(
    records: list[dict],
    route_types: dict[str, str] | None = None,
    junction_fraction: dict[str, float] | None = None,
    n_routes: int = N_ROUTES,
) -> dict:
    """DS and SR (in %), plus the ability rates of ``ability_scores`` when ``route_types`` is given."""
    ds = sum(route_score(r) for r in records) / n_routes  # route scores are already in 0..100
    out = {"DS": ds, "SR": 100 * sum(map(is_success, records)) / n_routes, "n_records": len(records)}
    if route_types is not None:
        out.update(ability_scores(records, route_types, junction_fraction))
    return out
