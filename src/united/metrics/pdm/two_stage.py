"""NAVSIM v2 two-stage (pseudo closed-loop) EPDMS aggregation over per-scene score rows.

As navsim v2.2 ``run_pdm_score.py`` (``create_scene_aggregators``, ``calculate_individual_mapping_scores``) with
``scoring/scene_aggregator.py::SceneAggregator``:

* the split lists mappings ``[now, prev, [[synthetic_now, synthetic_prev], ...]]`` (``reactive_all_mapping`` of
  ``train_test_split/navhard_two_stage.yaml``): an original frame, the original frame 0.5 s before it, and the
  synthetic (stage-2) scene pairs that start 4 s later and 3.5 s later;
* each stage-2 scene gets the weight exp(-d^2 / (2 sigma^2)), sigma^2 = 0.1, d = distance between the agent's
  stage-1 endpoint (the last pose of the planned trajectory, mapped from the scene's rear-axle frame into the
  global frame) and the stage-2 scene's start point (its ego rear axle, global); the synthetic-now scenes are
  weighted against the now frame's endpoint, the synthetic-prev scenes against the prev frame's endpoint, each
  group normalised on its own, uniform when the sum is ~0 (``np.isclose``) or NaN;
* per group and column: stage1 x sum(w x stage2); per mapping (group_now + group_prev) / 2; final = mean over the
  mappings. Every score column is aggregated this way (the score and each sub-score), NaN skipped in the mean;
* EC (two-frame extended comfort) is computed per (now, prev) pair, original and synthetic, and given to both
  frames of the pair before the scores are formed (``share_pair_comfort``).

The human false-positive filter applies to original scenes only (navsim main, pdm_score.py): score synthetic scenes with
``PDMScorer("v2", human_filter=False)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from ...data.geometry import pose_matrix, transform_points
from .scorer import PDMResult, combine

SIGMA_SQUARED = 0.1  # SceneAggregator.sigma_squared
COLUMNS: tuple[str, ...] = PDMResult.metric_names("v2")  # score, nc, dac, ddc, ttc, ep, tlc, lk, hc, ec


@dataclass(frozen=True)
class TwoStageMapping:
    """One entry of navsim's ``reactive_all_mapping``: original frames and their stage-2 scene pairs."""

    now: str
    prev: str
    second_stage: tuple[tuple[str, str], ...]  # (synthetic now, synthetic prev)

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """Every (now, prev) pair whose frames share one EC value."""
        return [(self.now, self.prev), *self.second_stage]

    @property
    def tokens(self) -> list[str]:
        return [t for pair in self.pairs for t in pair]


def parse_mappings(raw: Iterable) -> list[TwoStageMapping]:
    """``[[now, prev, [[synthetic_now, synthetic_prev], ...]], ...]`` as in the navsim split YAML."""
    out = []
    for entry in raw:
        now, prev, pairs = entry
        pairs = tuple((str(a), str(b)) for a, b in pairs)
        out.append(TwoStageMapping(str(now), str(prev), pairs))
    return out


def _pose(ego2global: np.ndarray) -> np.ndarray:
    m = np.asarray(ego2global, np.float64)
    return pose_matrix(*m) if m.shape == (3,) else m


def endpoint(trajectory: np.ndarray, ego2global: np.ndarray) -> np.ndarray:
    """Global (x, y) of the last pose of an (T, 3) trajectory given in the scene's rear-axle frame;
    ``ego2global`` is (4, 4) or a global (x, y, yaw) rear-axle pose."""
    last = np.asarray(trajectory, np.float64).reshape(-1, 3)[-1, :2]
    return transform_points(last, _pose(ego2global))


def start_point(ego2global: np.ndarray) -> np.ndarray:
    """Global (x, y) of the scene's ego rear axle."""
    return _pose(ego2global)[:2, 3].copy()


def gaussian_weights(end: np.ndarray, starts: np.ndarray, sigma_squared: float = SIGMA_SQUARED) -> np.ndarray:
    """Normalised exp(-|end - start|^2 / (2 sigma^2)) over the (N, 2) ``starts``; uniform if the sum is ~0 or NaN."""
    starts = np.asarray(starts, np.float64).reshape(-1, 2)
    if not len(starts):
        return np.zeros(0)
    d2 = ((starts - np.asarray(end, np.float64).reshape(2)) ** 2).sum(-1)
    w = np.exp(-d2 / (2 * sigma_squared))
    total = w.sum()
    if np.isnan(total) or np.isclose(total, 0.0):
        return np.full(len(w), 1.0 / len(w))
    return w / total


def _as_dict(row) -> dict:
    return dict(row.as_dict() if hasattr(row, "as_dict") else row)


def share_pair_comfort(rows: Mapping[str, Mapping], mappings: Iterable[TwoStageMapping]) -> dict[str, dict]:
    """Copy the EC of each pair's now frame (scored with ``previous`` = the prev frame) to its prev frame and
    recompute that frame's v2 score. Returns new rows; pairs with a frame missing are left as they are, and a
    NaN EC stays NaN (``combine`` then drops EC and its weight; navsim asserts instead)."""
    out = {t: _as_dict(r) for t, r in rows.items()}
    for m in mappings:
        for now, prev in m.pairs:
            if now in out and prev in out:
                out[prev]["ec"] = out[now]["ec"]
                out[prev]["score"] = float(combine(out[prev], "v2"))
    return out


def _nanmean(values: list[np.ndarray], n: int) -> np.ndarray:
    """Column means skipping NaN (pandas ``mean()``); NaN where a column has no value."""
    if not values:
        return np.full(n, np.nan)
    v = np.stack(values)
    count = (~np.isnan(v)).sum(0)
    return np.where(count > 0, np.nansum(v, 0) / np.maximum(count, 1), np.nan)


def two_stage_scores(
    rows: Mapping[str, Mapping],
    endpoints: Mapping[str, np.ndarray],
    start_points: Mapping[str, np.ndarray],
    mappings: Iterable[TwoStageMapping],
    columns: tuple[str, ...] = COLUMNS,
    sigma_squared: float = SIGMA_SQUARED,
) -> dict:
    """Pseudo closed-loop EPDMS of per-token score rows (``PDMResult`` or dicts with ``columns``).

    ``endpoints``: stage-1 token -> global endpoint (``endpoint``); ``start_points``: stage-2 token -> global start
    (``start_point``). Returns ``combined`` (the two-stage scores, ``combined["score"]`` = EPDMS), ``stage_one`` and
    ``stage_two`` (means of the stage-1 values and of the weighted stage-2 averages, navsim's
    extended_pdm_score_stage_one / _two rows), the stage-2 ``weights``, and what was missing.

    Missing scenes: a token without a row is left out of its group (the group's weights are normalised over the
    rest); a group with no stage-2 row, or a missing stage-1 row, is NaN and its mapping drops out of the mean.
    A missing endpoint or start point makes its group's weights uniform (navsim: NaN distance). navsim itself stops
    at a missing token (KeyError), falls back to weight 1 and EC 1 for every row and marks the pseudo closed-loop row
    invalid; here ``valid`` is False and the tokens are listed in ``missing`` / ``missing_points``."""
    rows = {t: _as_dict(r) for t, r in rows.items()}
    mappings = list(mappings)
    n = len(columns)
    nan = np.full(n, np.nan)
    missing, missing_points = set(), set()
    weights: dict[str, float] = {}
    mapping_scores, stage_one, stage_two = [], [], []

    def value(token: str) -> np.ndarray:
        if token not in rows:
            missing.add(token)
            return nan
        return np.array([float(rows[token].get(c, math.nan)) for c in columns])

    def point(table: Mapping, token: str) -> np.ndarray:
        if token not in table:
            missing_points.add(token)
            return np.full(2, np.nan)
        return np.asarray(table[token], np.float64).reshape(2)

    def group(first: str, second: list[str]) -> np.ndarray:
        s1 = value(first)
        present = [t for t in second if t in rows]
        missing.update(t for t in second if t not in rows)
        if present:
            end = point(endpoints, first) if first in rows else np.full(2, np.nan)
            w = gaussian_weights(end, np.stack([point(start_points, t) for t in present]), sigma_squared)
            weights.update(zip(present, w.tolist()))
            s2 = (w[:, None] * np.stack([value(t) for t in present])).sum(0) / w.sum()
        else:
            s2 = nan
        stage_one.append(s1)
        stage_two.append(s2)
        return s1 * s2

    for m in mappings:
        now = group(m.now, [a for a, _ in m.second_stage])
        prev = group(m.prev, [b for _, b in m.second_stage])
        mapping_scores.append((now + prev) / 2)

    def named(v: np.ndarray) -> dict[str, float]:
        return {c: float(x) for c, x in zip(columns, v)}

    key = columns.index("score") if "score" in columns else 0
    return {
        "combined": named(_nanmean(mapping_scores, n)),
        "stage_one": named(_nanmean(stage_one, n)),
        "stage_two": named(_nanmean(stage_two, n)),
        "weights": weights,
        "n_mappings": len(mappings),
        "n_mappings_scored": sum(not math.isnan(s[key]) for s in mapping_scores),
        "missing": sorted(missing),
        "missing_points": sorted(missing_points),
        "valid": not missing and not missing_points,
    }


__all__ = [
    "SIGMA_SQUARED",
    "COLUMNS",
    "TwoStageMapping",
    "parse_mappings",
    "endpoint",
    "start_point",
    "gaussian_weights",
    "share_pair_comfort",
    "two_stage_scores",
]
