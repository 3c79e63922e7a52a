"""benchmarks/bench_seed_spread.py: the one-factor split of a seeded table's spread into the training seed and the
scenes, exact on records built so that the seed and each set's scene noise are orthogonal within every row."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_seed_spread.py"
spec = importlib.util.spec_from_file_location("bench_seed_spread", BENCH)
bs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bs)

# Helmert contrasts of 5 runs: orthogonal to each other and to the row mean, so sample covariances are exact
Q = np.array([1.0, -1.0, 0.0, 0.0, 0.0])
E = {"val12": [1.0, 1.0, -2.0, 0.0, 0.0], "test12": [1.0, 1.0, 1.0, -3.0, 0.0], "heldout": [1.0, 1.0, 1.0, 1.0, -4.0]}
LAMBDA = {"val12": 3.0, "test12": 5.0, "heldout": 2.0}  # how far each set moves with the run's quality q
NOISE = {"val12": 0.5, "test12": 0.25, "heldout": 1.0}


def within_row_variance(s: str) -> float:
    """The sample variance over a row's 5 runs of x_S: the seed's part plus the scenes' (orthogonal by design)."""
    return LAMBDA[s] ** 2 * float(Q @ Q) / 4 + NOISE[s] ** 2 * float(np.dot(E[s], E[s])) / 4


def write_rows(root: Path, means: dict[str, float]) -> None:
    """Two rows of 5 runs: x_S = mean + lambda_S q + noise_S e_S, as job records of docs/runs and a held-out dir."""
    for r, (row, mean) in enumerate(means.items()):
        for i in range(5):
            x = {s: (mean + LAMBDA[s] * Q[i] + NOISE[s] * E[s][i]) / 100 for s in LAMBDA}
            job = root / "table4" / f"t4_s{r}" / str(i)
            (job / ".hydra").mkdir(parents=True)
            (job / ".hydra" / "overrides.yaml").write_text(f"- paradigm={row}\n- seed={i}\n")
            (job / "metrics.json").write_text(json.dumps({"val/pdms": x["val12"], "test/pdms": x["test12"]}))
            held = root / "heldout" / f"t4_s{r}_{i}"
            held.mkdir(parents=True)
            (held / "metrics.json").write_text(json.dumps({"test/pdms": x["heldout"]}))


def test_the_seed_variance_of_each_set_is_recovered_exactly(tmp_path):
    write_rows(tmp_path, {"t4_id0": 80.0, "unitd": 70.0})  # row means differ: pooling is within rows
    rows, sets = bs.collect(tmp_path, tmp_path / "heldout")
    assert sets == ["val12", "test12", "heldout"] and sorted(rows) == ["t4_id0", "unitd"]
    q2 = float(Q @ Q) / 4  # the sample variance of q over 5 runs
    for s in sets:
        var, dof = bs.pooled_cov(rows, s, s)
        assert dof == 8
        assert var == pytest.approx(within_row_variance(s))
    assert bs.seed_variance(rows, sets) == pytest.approx({s: LAMBDA[s] ** 2 * q2 for s in sets})


def test_two_sets_identify_no_seed_variance_and_a_missing_heldout_score_is_named(tmp_path):
    write_rows(tmp_path, {"t4_id0": 80.0})
    rows, sets = bs.collect(tmp_path, None)
    assert sets == ["val12", "test12"] and bs.seed_variance(rows, sets) == {}
    (tmp_path / "heldout" / "t4_s0_3" / "metrics.json").unlink()
    with pytest.raises(FileNotFoundError, match="t4_s0_3"):
        bs.collect(tmp_path, tmp_path / "heldout")


def test_bench_planner_tables_give_the_selection_loss(tmp_path):
    table = tmp_path / "t4_s0a_0.md"
    table.write_text(
        "132 test clips; NAVSIM v1 PDMS\n\n| planner | pdms | nc | L2 |\n|---|---|---|---|\n"
        "| UniTeD, as evaluated | 0.750 | 0.985 | 2.02 |\n| UniTeD, oracle selection | 0.944 | 1.000 | 0.91 |\n"
    )
    assert bs.planner_scores(table, "pdms") == pytest.approx(
        {"evaluated": 75.0, "oracle": 94.4, "selection loss": 19.4}
    )
    assert bs.planner_scores(table, "nc")["selection loss"] == pytest.approx(1.5)
    table.write_text(table.read_text().replace("oracle selection", "clean start"))
    with pytest.raises(ValueError, match="t4_s0a_0.md.*oracle selection"):
        bs.planner_scores(table, "pdms")


def test_a_group_of_rows_is_pooled_against_the_rest_with_the_pooled_standard_error(tmp_path):
    write_rows(tmp_path, {"t4_id0": 80.0, "unitd": 70.0})
    rows, _ = bs.collect(tmp_path, tmp_path / "heldout")
    inside, outside, se, welch = bs.group_gap(rows, "test12", {"t4_id0"})
    var = within_row_variance("test12")
    assert (inside, outside, se, welch) == pytest.approx((80.0, 70.0, *[np.sqrt(var) * np.sqrt(1 / 5 + 1 / 5)] * 2))


def test_a_run_with_overrides_of_its_own_is_a_row_of_its_own_and_each_side_keeps_its_variance(tmp_path):
    write_rows(tmp_path, {"unitd": 70.0})
    for i, x in enumerate([0.80, 0.84]):  # the probe: 2 runs of the same paradigm, one more override
        job = tmp_path / "plan_cls" / f"pcls2_s{i}" / "0"
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(
            f"- paradigm=unitd\n- seed={i}\n- ablation=table4\n- 'model.net.loss_weights={{plan/cls:2.0}}'\n"
        )
        (job / "metrics.json").write_text(json.dumps({"val/pdms": x, "test/pdms": x}))
    probe = "unitd model.net.loss_weights={plan/cls:2.0}"
    rows, _ = bs.collect(tmp_path, None)
    assert sorted(rows) == ["unitd"]  # the tables' folders alone by default
    rows, _ = bs.collect(tmp_path, None, folders="table4,plan_cls")
    assert sorted(rows) == ["unitd", probe] and len(rows[probe]) == 2 and len(rows["unitd"]) == 5
    inside, outside, se, welch = bs.group_gap(rows, "test12", {probe})
    var_probe = 8.0  # (80, 84) in percent: the sample variance of two runs 4 points apart
    var_unitd = within_row_variance("test12")
    pooled = (var_probe * 1 + var_unitd * 4) / 5
    assert (inside, outside) == pytest.approx((82.0, 70.0))
    assert se == pytest.approx(np.sqrt(pooled * (1 / 2 + 1 / 5)))
    assert welch == pytest.approx(np.sqrt(var_probe / 2 + var_unitd / 5))
