"""What the seed spread of a seeded ablation table is made of: the training seed, or the few scenes it is scored on.

Every training run of the tables (``docs/runs/table*/SWEEP/JOB``: ``metrics.json`` and ``.hydra/overrides.yaml``)
was scored on two independent 12-scene splits (val, test). ``--heldout DIR`` adds the same checkpoints scored on a
third, larger set of scenes (``DIR/SWEEP_JOB/metrics.json``, its ``test/pdms``; e.g. the 48 scenes of an
independent world, docs/experiments.md has the command). Within a row (one ``paradigm=``), a run's score on a
scene set S is

    x_S = mu_S(row) + lambda_S q + e_S,   var(q) = 1 (the training seed),   e_S the scenes' noise, var ~ 1 / scenes_S

(lambda_S: how far a set's scores move with the quality of a run; sets of other difficulty move by other amounts).
The e_S of disjoint scene sets are independent, so the pooled within-row covariance of two sets is lambda_a lambda_b,
and with three sets each set's seed variance lambda_a^2 = cov(a, b) cov(a, c) / cov(b, c) (a one-factor model);
the rest of its variance is what its scenes add. The seeds a row needs to resolve a gap of ``--gap`` points at 2
standard deviations follow (n >= 8 s^2 / gap^2) for each set as it is, and for the same set with infinitely many
scenes (lambda_S^2 alone).

``--planner DIR`` adds, per run, the output of ``bench_planner.py CKPT --split test --planners evaluated,oracle``
(``DIR/SWEEP_JOB.md``): the checkpoint as evaluated, with the candidate nearest the logged plan taken instead of the
best-scored one (oracle selection), and the difference (what the score head's choice costs). Their spreads say
whether runs differ in the candidates they propose or in the one they pick.

``--group ROWS`` pools the runs of some rows (e.g. the regression planners) against the others; the standard error
of the difference is printed from the variance pooled over all rows and from each side's own within-row variance.
``--folders`` reads other record folders than the tables' (e.g. ``table4,plan_cls``, the planning-score weight
probe): a run whose overrides add to its paradigm's (``model.net.loss_weights=...``) is a row of its own, named by
the paradigm and those overrides; ``--rows`` keeps only the named rows.

    .venv/bin/python benchmarks/bench_seed_spread.py docs/runs --heldout docs/runs/heldout48 [--planner DIR] \
        [--group t4_id0,t4_id2,t5_id0] [--metric comfort] [--folders table4,plan_cls --rows ROWS]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from united.utils.sweep_summary import job_overrides

# overrides every run of the tables sets, and so do not name a row
SHARED_OVERRIDES = {"paradigm", "seed", "+experiment", "ablation", "baselines"}
PLANNER_ROWS = {"evaluated": "UniTeD, as evaluated", "oracle": "UniTeD, oracle selection"}


def planner_scores(path: Path, metric: str) -> dict[str, float]:
    """{evaluated, oracle, selection loss}: ``metric`` in percent from a bench_planner.py output table."""
    lines = [[c.strip() for c in line.strip().strip("|").split("|")] for line in path.read_text().splitlines()]
    header = next((cells for cells in lines if cells[0] == "planner"), None)
    table = {cells[0]: cells for cells in lines if header and len(cells) == len(header)}
    missing = [name for name in PLANNER_ROWS.values() if name not in table]
    if header is None or metric not in header or missing:
        raise ValueError(f"{path}: no bench_planner.py table with a '{metric}' column and the rows {missing}")
    out = {key: 100 * float(table[name][header.index(metric)]) for key, name in PLANNER_ROWS.items()}
    return {**out, "selection loss": out["oracle"] - out["evaluated"]}


def row_name(overrides: dict[str, str]) -> str:
    """The paradigm, followed by the overrides of the run that the tables' runs do not all set."""
    extra = [f"{k}={v}" for k, v in sorted(overrides.items()) if k not in SHARED_OVERRIDES]
    return " ".join([overrides["paradigm"], *extra])


def collect(
    runs: Path,
    heldout: Path | None,
    metric: str = "pdms",
    planner: Path | None = None,
    folders: str = "table*",
) -> tuple[dict[str, list[dict[str, float]]], list[str]]:
    """{row: [{column: metric in percent}]} for every training job under ``runs/FOLDER/SWEEP/JOB`` (``folders``:
    comma-separated globs; a row is a paradigm and its extra overrides, ``row_name``), and the scene sets among the
    columns (val12, test12 and, with ``heldout``, heldout); ``planner`` adds the bench_planner columns."""
    sets = ["val12", "test12"] + (["heldout"] if heldout else [])
    rows: dict[str, list[dict[str, float]]] = defaultdict(list)
    records = sorted({m for folder in folders.split(",") for m in runs.glob(f"{folder}/*/*/metrics.json")})
    for metrics in records:
        job = metrics.parent
        m = json.loads(metrics.read_text())
        scores = {"val12": 100 * m[f"val/{metric}"], "test12": 100 * m[f"test/{metric}"]}
        if heldout:
            held = heldout / f"{job.parent.name}_{job.name}" / "metrics.json"
            if not held.is_file():
                raise FileNotFoundError(f"{held}: no held-out score for the training job {job}")
            scores["heldout"] = 100 * json.loads(held.read_text())[f"test/{metric}"]
        if planner:
            scores.update(planner_scores(planner / f"{job.parent.name}_{job.name}.md", metric))
        rows[row_name(job_overrides(job))].append(scores)
    if not rows:
        raise FileNotFoundError(f"{runs}: no training job records under {folders}/SWEEP/JOB/metrics.json")
    return dict(rows), sets


def pooled_cov(rows: dict[str, list[dict[str, float]]], a: str, b: str) -> tuple[float, int]:
    """Within-row covariance of sets a and b pooled over the rows (nan without a row of two runs), and its degrees
    of freedom."""
    total, dof = 0.0, 0
    for runs in rows.values():
        xa, xb = np.array([r[a] for r in runs]), np.array([r[b] for r in runs])
        total += float(((xa - xa.mean()) * (xb - xb.mean())).sum())
        dof += len(runs) - 1
    return total / dof if dof else math.nan, dof


def seed_variance(rows: dict[str, list[dict[str, float]]], sets: list[str]) -> dict[str, float]:
    """{set: lambda_set^2}, the training seed's part of a run's within-row variance on each of three scene sets
    (the one-factor model of the module docstring: cov(a, b) cov(a, c) / cov(b, c)); {} for fewer sets."""
    if len(sets) != 3:
        return {}
    cov = {(a, b): pooled_cov(rows, a, b)[0] for a in sets for b in sets if a != b}
    return {a: cov[a, b] * cov[a, c] / cov[b, c] for a in sets for b, c in [[s for s in sets if s != a]]}


def group_gap(
    rows: dict[str, list[dict[str, float]]], column: str, group: set[str]
) -> tuple[float, float, float, float]:
    """Mean of ``column`` over the runs of the rows in ``group``, over the runs of the other rows, and two standard
    errors of their difference: from the within-row variance pooled over all rows, s sqrt(1/n_group + 1/n_others),
    and from each side's own pooled within-row variance, sqrt(s_group^2/n_group + s_others^2/n_others) (Welch's)."""
    sides = [{k: v for k, v in rows.items() if (k in group) == inside} for inside in (True, False)]
    n = [sum(len(runs) for runs in side.values()) for side in sides]
    means = [float(np.mean([r[column] for runs in side.values() for r in runs])) for side in sides]
    s = math.sqrt(pooled_cov(rows, column, column)[0])
    welch = math.sqrt(sum(pooled_cov(side, column, column)[0] / k for side, k in zip(sides, n)))
    return means[0], means[1], s * math.sqrt(1 / n[0] + 1 / n[1]), welch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, help="docs/runs: table*/SWEEP/JOB training records")
    parser.add_argument("--heldout", type=Path, help="DIR/SWEEP_JOB/metrics.json: the same checkpoints on more scenes")
    parser.add_argument("--heldout-scenes", type=int, default=48, help="scenes of the held-out set")
    parser.add_argument("--planner", type=Path, help="DIR/SWEEP_JOB.md: bench_planner.py --planners evaluated,oracle")
    parser.add_argument("--metric", default="pdms", help="the metrics.json term (without split): pdms, comfort, ...")
    parser.add_argument("--group", help="comma-separated rows (e.g. the regression planners) pooled against the rest")
    parser.add_argument("--gap", type=float, default=2.0, help="gap between two rows to resolve, in points")
    parser.add_argument("--folders", default="table*", help="comma-separated globs of record folders under RUNS")
    parser.add_argument("--rows", help="comma-separated rows to keep (the names the table prints)")
    args = parser.parse_args()
    rows, sets = collect(args.runs, args.heldout, args.metric, args.planner, args.folders)
    if args.rows:
        keep = args.rows.split(",")
        if not set(keep) <= set(rows):
            parser.error(f"--rows: {sorted(set(keep) - set(rows))} are not among the rows {sorted(rows)}")
        rows = {k: v for k, v in rows.items() if k in keep}
    columns = list(next(iter(rows.values()))[0])
    scenes = {"val12": 12, "test12": 12, "heldout": args.heldout_scenes}
    n_runs = sum(len(r) for r in rows.values())

    print(f"{n_runs} runs in {len(rows)} rows; {args.metric} in percent, mean ± std over seeds per row\n")
    print("| row | seeds | " + " | ".join(columns) + " |")
    print("|---|---|" + "---|" * len(columns))
    for name, runs in sorted(rows.items()):
        cells = []
        for s in columns:
            x = np.array([r[s] for r in runs])
            cells.append(f"{x.mean():.1f} ± {x.std(ddof=1):.1f}" if len(x) > 1 else f"{x[0]:.1f}")
        print(f"| `{name}` | {len(runs)} | " + " | ".join(cells) + " |")
    every = {s: [r[s] for runs in rows.values() for r in runs] for s in columns}
    print(f"| all runs | {n_runs} | " + " | ".join(f"{np.mean(every[s]):.1f}" for s in columns) + " |")
    if args.group:
        group = set(args.group.split(","))
        if not group <= set(rows) or group == set(rows):
            parser.error(f"--group: {sorted(group)} must be some, not all, of the rows {sorted(rows)}")
        print(f"\npooled: {sorted(group)} against the other rows (difference / its standard error: all rows' variance,")
        print("each side's own)")
        for s in columns:
            inside, outside, se, welch = group_gap(rows, s, group)
            gap = inside - outside
            print(f"  {s}: {inside:.1f} vs {outside:.1f} ({gap / se:+.1f} SE, {gap / welch:+.1f} SE own)")

    var = {s: pooled_cov(rows, s, s) for s in columns}
    dof = var[sets[0]][1]
    print(f"\npooled within-row std ({dof} df): " + ", ".join(f"{s} {math.sqrt(v):.2f}" for s, (v, _) in var.items()))
    for a, b in itertools.combinations(sets, 2):
        c = pooled_cov(rows, a, b)[0]
        print(f"within-row covariance {a} x {b}: {c:.1f} (correlation {c / math.sqrt(var[a][0] * var[b][0]):+.2f})")
    if args.planner:  # do runs differ in the candidates they propose, or in the one they pick?
        for a, b in (("evaluated", "oracle"), ("evaluated", "selection loss")):
            c = pooled_cov(rows, a, b)[0]
            print(f"within-row correlation {a} x {b}: {c / math.sqrt(var[a][0] * var[b][0]):+.2f}")
    seed_var = seed_variance(rows, sets)
    everything = np.array([[r[s] for s in sets] for runs in rows.values() for r in runs])
    print("\nacross all runs (rows included), correlation of the sets:")
    for (i, a), (j, b) in itertools.combinations(enumerate(sets), 2):
        print(f"  {a} x {b}: {np.corrcoef(everything[:, i], everything[:, j])[0, 1]:+.2f}")

    print(f"\nseeds per row to resolve a {args.gap:g}-point gap at 2 std (n >= 8 s^2 / gap^2):")
    for s in sets:
        v = var[s][0]
        line = f"  {s} ({scenes[s]} scenes): std {math.sqrt(v):.2f}, n >= {8 * v / args.gap**2:.0f}"
        if s in seed_var:
            share = seed_var[s] / v
            line += (
                f"; the training seed {math.sqrt(max(seed_var[s], 0)):.2f} ({100 * share:.0f} % of the variance),"
                f" the scenes {math.sqrt(max(v - seed_var[s], 0)):.2f}; with infinitely many scenes"
                f" n >= {8 * max(seed_var[s], 0) / args.gap**2:.0f}"
            )
        print(line)


if __name__ == "__main__":
    main()
