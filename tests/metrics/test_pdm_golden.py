"""PDMS v1 sub-scores equal navsim v1.1's on hand-built scenarios.

The numbers in tests/fixtures/golden/pdm/pdm_v1.json were computed by the official code (navsim v1.1 metric
cache PDM-Closed + navsim.evaluate.pdm_score) with tests/fixtures/golden/pdm/make_goldens.py."""

import json
import sys
from pathlib import Path

import pytest

from united.metrics.pdm import PDMScenario, PDMScorer

GOLDEN = Path(__file__).parents[1] / "fixtures" / "golden" / "pdm"
sys.path.insert(0, str(GOLDEN))
from scenarios import SCENARIOS, build  # noqa: E402

EXPECTED = json.loads((GOLDEN / "pdm_v1.json").read_text())["scenes"]
COLUMNS = ("nc", "dac", "ddc", "ttc", "comfort", "ep", "score", "progress")


def test_fixture_covers_every_scenario():
    assert set(EXPECTED) == set(SCENARIOS) and len(SCENARIOS) >= 10


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_v1_matches_navsim(name):
    clip, trajectory = build(name)
    result = PDMScorer("v1").score(PDMScenario.from_clip(clip), trajectory).as_dict()
    got = {k: round(result[k], 4) for k in COLUMNS}
    assert got == pytest.approx({k: EXPECTED[name][k] for k in COLUMNS}, abs=1e-3)


@pytest.mark.parametrize(
    "name",
    [
        "free_road",
        "slow_agent_speed_limit_8",
        "static_object_hit",
        "stopped_ego_hit_from_behind",
        "lead_vehicle_followed",
    ],
)
def test_reference_matches_pdm_closed(name):
    """The PDM-Closed reference itself (rear-axle x at 1, 2, 4 s of the chosen IDM proposal)."""
    scenario = PDMScenario.from_clip(build(name)[0])
    reference = PDMScorer("v1").reference(scenario)
    assert reference[[10, 20, 40], 0].tolist() == pytest.approx(EXPECTED[name]["reference_x_at_1_2_4s"], abs=1e-3)
