"""PDM-Closed's route correction and lane-graph centerline on a nuPlan map with lane links equal navsim's.

The map scenes (tests/fixtures/golden/pdm/linked_map.py) were scored by the official code on the devkit's own
``NuPlanMap`` over the same GeoPackage: navsim v1.1 (make_goldens.py -> pdm_v1.json ``map_scenes``) and navsim main
(make_goldens_v2.py -> pdm_v2.json ``map_scenes``), with the corrected route PDM-Closed used
(``route_roadblock_correction``, navsim pdm_planner/utils/route_utils.py)."""

import json
import random
import sys
from collections import deque
from pathlib import Path

import pytest

from united.data.nuplan_map import NuplanMap
from united.metrics.pdm import PDMScenario, PDMScorer

GOLDEN = Path(__file__).parents[1] / "fixtures" / "golden" / "pdm"
sys.path.insert(0, str(GOLDEN))
from linked_map import MAP_SCENES, build_map_scene, write_map  # noqa: E402

V1 = json.loads((GOLDEN / "pdm_v1.json").read_text())["map_scenes"]
V2 = json.loads((GOLDEN / "pdm_v2.json").read_text())["map_scenes"]
V1_COLUMNS = ("nc", "dac", "ddc", "ttc", "comfort", "ep", "score")
V2_COLUMNS = ("nc", "dac", "ddc", "tlc", "ttc", "ep", "lk", "hc", "score")
PROGRESS = ("progress", "reference_progress")  # metres: relative 1e-4


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    gpkg = write_map(tmp_path_factory.mktemp("linked_map"))
    nuplan = NuplanMap(gpkg)
    return {name: build_map_scene(name, gpkg, nuplan) for name in MAP_SCENES}


def test_fixture_covers_every_correction():
    assert set(V1) == set(V2) == set(MAP_SCENES) and len(MAP_SCENES) >= 3
    for name, (_, _, _, raw, corrected) in MAP_SCENES.items():
        assert V1[name]["route_roadblock_ids"] == V2[name]["route_roadblock_ids"] == corrected != raw, name
    assert any(s["ddc"] < 1.0 for s in V2.values())  # the loop cut turns a lane wrong-way


@pytest.mark.parametrize("name", sorted(MAP_SCENES))
def test_corrected_route_and_route_lanes_match_navsim(scenes, name):
    mp = scenes[name][0].current.map
    assert [str(b) for b in mp.route_roadblock_ids] == V1[name]["route_roadblock_ids"]
    near = {str(i) for i in mp.centerline_ids}  # the official lists every lane of the route, we the ones in range
    assert {str(i) for i in mp.route_lane_ids} == set(V1[name]["route_lane_ids"]) & near


@pytest.mark.parametrize("name", sorted(MAP_SCENES))
def test_v1_on_linked_map_matches_navsim(scenes, name):
    clip, trajectory, _ = scenes[name]
    scenario = PDMScenario.from_clip(clip)
    scorer = PDMScorer("v1")
    result = scorer.score(scenario, trajectory).as_dict()
    assert {k: result[k] for k in V1_COLUMNS} == pytest.approx({k: V1[name][k] for k in V1_COLUMNS}, abs=1e-3)
    assert {k: result[k] for k in PROGRESS} == pytest.approx({k: V1[name][k] for k in PROGRESS}, rel=1e-4)
    reference = scorer.reference(scenario)  # PDM-Closed along the Dijkstra centerline through the connectors
    assert reference[[10, 20, 40], 0].tolist() == pytest.approx(V1[name]["reference_x_at_1_2_4s"], abs=1e-3)


@pytest.mark.parametrize("name", sorted(MAP_SCENES))
def test_v2_on_linked_map_matches_navsim(scenes, name):
    clip, trajectory, _ = scenes[name]
    result = PDMScorer("v2").score(PDMScenario.from_clip(clip), trajectory).as_dict()
    assert {k: result[k] for k in V2_COLUMNS} == pytest.approx({k: V2[name][k] for k in V2_COLUMNS}, abs=1e-3)
    assert {k: result[k] for k in PROGRESS} == pytest.approx({k: V2[name][k] for k in PROGRESS}, rel=1e-4)


def _queue_bfs(outgoing, incoming, start, targets, max_depth, forward):
    """navsim BreadthFirstSearchRoadBlock.search as written there: a queue with level markers, no visited set,
    parents per (block, depth), overwritten by the last block to queue it."""
    edges = outgoing if forward else incoming
    queue, parent, depth = deque([start, None]), {(start, 1): None}, 1
    while queue:
        current = queue.popleft()
        if depth > max_depth:
            return None
        if current is None:
            depth += 1
            queue.append(None)
            if queue[0] is None:
                return None
            continue
        if current in targets:
            path, key = [current], (current, depth)
            while parent[key] is not None:
                path.append(parent[key])
                key = (parent[key], key[1] - 1)
            return path[::-1] if forward else path
        for n in edges.get(current, []):
            queue.append(n)
            parent[(n, depth + 1)] = current
    return None


def test_roadblock_search_equals_the_official_queue_on_graphs_with_cycles():
    rng = random.Random(0)
    for _ in range(500):
        n = rng.randint(2, 8)
        outgoing, incoming = {}, {}
        for a in range(n):
            for b in rng.sample(range(n), rng.randint(0, min(3, n))):
                outgoing.setdefault(a, []).append(b)
                incoming.setdefault(b, []).append(a)
        nuplan = object.__new__(NuplanMap)  # the search reads the graph only
        nuplan.outgoing, nuplan.incoming, nuplan._searches = outgoing, incoming, {}
        start, targets = rng.randrange(n), rng.sample(range(n), rng.randint(1, min(3, n)))
        depth, forward = rng.randint(1, 7), rng.random() < 0.5
        assert nuplan._search(start, targets, depth, forward) == _queue_bfs(
            outgoing, incoming, start, set(targets), depth, forward
        )
