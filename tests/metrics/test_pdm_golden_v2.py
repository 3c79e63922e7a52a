"""EPDMS v2 sub-scores equal navsim main's (one-stage, non-reactive) on hand-built scenarios.

The numbers in tests/fixtures/golden/pdm/pdm_v2.json were computed by the official code (navsim main metric cache,
navsim.evaluate.pdm_score with the human filter, SceneAggregator's two-frame comfort) with
tests/fixtures/golden/pdm/make_goldens_v2.py."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from united.metrics.pdm import PDMScenario, PDMScorer
from united.metrics.pdm.comfort import V2_WINDOWS, comfort_checks, ec_features, extended_comfort, to_center

GOLDEN = Path(__file__).parents[1] / "fixtures" / "golden" / "pdm"
sys.path.insert(0, str(GOLDEN))
from scenarios import EC_PAIRS, SCENARIOS_V2, SYNTHETIC, build_pair, build_v2  # noqa: E402

FIXTURE = json.loads((GOLDEN / "pdm_v2.json").read_text())
COLUMNS = ("nc", "dac", "ddc", "tlc", "ttc", "ep", "lk", "hc", "score")
PROGRESS = ("progress", "reference_progress")  # metres: relative 1e-4 (the scores at 1e-3)


def _check(result: dict, expected: dict, columns=COLUMNS) -> None:
    assert {k: result[k] for k in columns} == pytest.approx({k: expected[k] for k in columns}, abs=1e-3)
    assert {k: result[k] for k in PROGRESS} == pytest.approx({k: expected[k] for k in PROGRESS}, rel=1e-4)


def test_fixture_covers_every_scenario():
    assert set(FIXTURE["scenes"]) == set(SCENARIOS_V2) and set(FIXTURE["pairs"]) == set(EC_PAIRS)
    scenes = FIXTURE["scenes"].values()
    for metric in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc"):  # every sub-score fails somewhere
        assert any(s[metric] < 1.0 for s in scenes), metric
    assert {p["now"]["ec"] for p in FIXTURE["pairs"].values()} == {0.0, 1.0}


@pytest.mark.parametrize("name", sorted(SCENARIOS_V2))
def test_v2_matches_navsim(name):
    clip, trajectory = build_v2(name)
    scorer = PDMScorer("v2", human_filter=name not in SYNTHETIC)  # navsim filters original frames only
    result = scorer.score(PDMScenario.from_clip(clip), trajectory).as_dict()
    assert np.isnan(result["ec"])  # no previous frame: EC and its weight drop out, as navsim's pdm_score
    _check(result, FIXTURE["scenes"][name])


@pytest.mark.parametrize("name", sorted(EC_PAIRS))
def test_v2_two_frame_comfort_matches_navsim(name):
    (clip, trajectory), (prev_clip, prev_trajectory) = build_pair(name)
    previous = (PDMScenario.from_clip(prev_clip), prev_trajectory)
    result = PDMScorer("v2").score(PDMScenario.from_clip(clip), trajectory, previous=previous).as_dict()
    _check(result, FIXTURE["pairs"][name]["now"], (*COLUMNS, "ec"))


def test_comfort_helpers_match_navsim():
    """Centre-shifted accelerations, the six HC checks and the EC features on the fixture's fixed states."""
    ref = FIXTURE["functions"]
    states, other = np.array(ref["states"])[None], np.array(ref["other_states"])[None]
    np.testing.assert_allclose(to_center(states)[0, :, 5:7], ref["centre_acceleration"], atol=1e-9)
    assert comfort_checks(states, V2_WINDOWS)[0].tolist() == ref["comfortable"]
    for name, values in ref["features"].items():
        np.testing.assert_allclose(ec_features(states, name)[0], values, atol=1e-6, err_msg=name)
    assert bool(extended_comfort(states, other)[0]) == ref["two_frame"]
