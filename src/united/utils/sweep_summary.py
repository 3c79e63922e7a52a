"""A Hydra callback that tabulates every run of a multirun: ``summary.csv`` and ``summary.md`` in the sweep dir,
and for an ablation sweep (``ablation=table4`` ...) ``ablation.md``: mean ± std over the replicas of each row
(seeds, or the checkpoints an inference sweep evaluates) with the paper's number beside each mean.

Each job writes ``metrics.json`` (final metrics) into its own output directory; this callback reads them
after the sweep, so the ablation tables of the paper come out of one ``-m`` command. A sweep split into several
``-m`` commands (one per seed, per machine or per cluster job) is tabulated as one with the command line:

    python -m united.utils.sweep_summary OUT SWEEP_DIR [SWEEP_DIR ...]

Rows two tables share (Table 4's ID 2 and UniTeD are Table 5's IDs 1 and 4) are trained once: ``--ablation table5``
tabulates the jobs of any sweeps under that preset, taking the rows it names, provided each row's replicas are one
model (the same config apart from the seed and the ablation block).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from united.utils.checkpoint import CONF_DIR

log = logging.getLogger(__name__)


def job_overrides(job_dir: Path) -> dict[str, str]:
    path = job_dir / ".hydra" / "overrides.yaml"
    lines = path.read_text().splitlines() if path.exists() else []
    pairs = [line.lstrip("- ").strip().strip("'\"") for line in lines if line.strip().startswith("-")]
    return dict(p.split("=", 1) for p in pairs if "=" in p)


def _jobs(sweep_dir: Path) -> list[Path]:
    return sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))


def _named_jobs(sweep_dirs: tuple[Path, ...] | list[Path]) -> list[tuple[int | str, Path]]:
    """Each job of the sweep(s) with its name in the tables: its number, or ``SWEEP/NUM`` for several sweeps."""
    several = len(sweep_dirs) > 1
    return [(f"{d.name}/{job.name}" if several else int(job.name), job) for d in sweep_dirs for job in _jobs(d)]


def collect_runs(*sweep_dirs: Path, keep: tuple[str, ...] = ()) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per job of the sweep(s): the overrides that vary across all jobs (and those in ``keep``, such as
    the option naming an ablation's rows, even where one value ran), then its final metrics (a job without
    metrics.json is reported as failed, never dropped); and the names of those overrides. Jobs of several sweeps
    are named ``SWEEP/NUM``."""
    named = _named_jobs(sweep_dirs)
    overrides = [job_overrides(job) for _, job in named]
    keys = sorted({k for o in overrides for k in o})
    swept = [k for k in keys if len({o.get(k) for o in overrides}) > 1 or k in keep] or keys
    rows = []
    for (name, job), over in zip(named, overrides):
        row: dict[str, Any] = {"job": name, **{k: over.get(k) for k in swept}}
        metrics_file = job / "metrics.json"
        if metrics_file.exists():
            row.update(json.loads(metrics_file.read_text()))
        else:
            row["status"] = "failed (no metrics.json)"
        rows.append(row)
    return rows, swept


def write_summary(sweep_dir: Path, rows: list[dict[str, Any]]) -> tuple[Path, Path]:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    csv_path, md_path = sweep_dir / "summary.csv", sweep_dir / "summary.md"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)

    def fmt(v: Any) -> str:
        return f"{v:.4f}" if isinstance(v, float) else ("" if v is None else str(v))

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(row.get(c)) for c in columns) + " |" for row in rows]
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


# Replicas of one ablation row: training seeds, or the checkpoints an inference-only sweep evaluates.
REPLICA_KEYS = ("seed", "ckpt_path")
# Overrides that never tell two rows apart: the replicas, and the preset that names the table
NOT_A_ROW = (*REPLICA_KEYS, "ablation")
# NAVSIM v1 terms (the paper reports percent) and the perception metrics of the jointly decoded tasks
ABLATION_METRICS = ("pdms", "nc", "dac", "ttc", "ep", "comfort", "det/mAP", "map/mAP")
PERCENT = {"pdms", "nc", "dac", "ttc", "ep", "comfort"}


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (n - 1; 0 for a single value)."""
    mean = sum(values) / len(values)
    var = sum((v - mean) ** 2 for v in values) / (len(values) - 1) if len(values) > 1 else 0.0
    return mean, math.sqrt(var)


def _parsed(value: Any) -> Any:
    """An override's value as YAML reads it: Hydra records a swept ``false`` as ``False`` and ``0.50`` as ``0.5``
    in a job's overrides, so the paper's row names are matched by value, not by spelling."""
    return yaml.safe_load(str(value))


def ablation_table(rows: list[dict[str, Any]], swept: list[str], ablation: dict[str, Any]) -> str:
    """Markdown: one line per setting of the swept options other than the replica keys, each metric as
    mean ± std over its replicas (NAVSIM terms in percent, as the paper), then the paper's value for the row named
    by ``ablation.key``. Failed jobs are counted in the row, never dropped silently."""
    split, key, paper = ablation["split"], ablation["key"], ablation.get("paper") or {}
    swept = [k for k in swept if k not in NOT_A_ROW]
    settings: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        settings.setdefault(tuple(row.get(k) for k in swept), []).append(row)
    metrics = [m for m in ABLATION_METRICS if any(f"{split}/{m}" in r for r in rows)]
    head = [*swept, "n", *metrics, *(f"paper {m}" for m in metrics if m in PERCENT)]
    lines = [f"### {ablation['name']} ({split} split, mean ± std over replicas)", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for setting, group in settings.items():
        done = [r for r in group if "status" not in r]
        cells = [str(v) for v in setting] + [
            f"{len(done)}" + (f" ({len(group) - len(done)} failed)" if len(done) < len(group) else "")
        ]
        for m in metrics:
            values = [float(r[f"{split}/{m}"]) * (100 if m in PERCENT else 1) for r in done if f"{split}/{m}" in r]
            digits = 2 if m in PERCENT else 3  # mAP near chance needs its third digit
            cells.append("{:.{d}f} ± {:.{d}f}".format(*mean_std(values), d=digits) if values else "")
        value = _parsed(dict(zip(swept, setting)).get(key))
        reference = next((ref for name, ref in paper.items() if _parsed(name) == value), {})
        cells += [f"{reference[m]}" if m in reference else "" for m in metrics if m in PERCENT]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summarise(
    out: Path,
    sweep_dirs: list[Path],
    ablation: dict[str, Any] | None,
    rows: list[dict[str, Any]] | None = None,
    swept: list[str] | None = None,
) -> None:
    """summary.md / summary.csv of the sweep(s) (or of the given rows of them) into ``out``, and ``ablation.md``
    when the sweep is an ablation."""
    if rows is None:
        rows, swept = collect_runs(*sweep_dirs, keep=(ablation["key"],) if ablation else ())
    csv_path, md_path = write_summary(out, rows)
    log.info("Sweep summary: %s and %s", md_path, csv_path)
    print(f"Sweep summary written to {md_path}")
    if rows and ablation:
        table = out / "ablation.md"
        table.write_text(ablation_table(rows, swept, ablation))
        print(f"Ablation table written to {table}")


class SweepSummary(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if sweep_dir.exists():
            ablation = config.get("ablation")
            summarise(sweep_dir, [sweep_dir], ablation and OmegaConf.to_container(ablation, resolve=True))


def _job_config(job_dir: Path) -> dict[str, Any]:
    path = job_dir / ".hydra" / "config.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}


def _recorded_ablation(sweep_dirs: list[Path]) -> dict[str, Any] | None:
    """The ``ablation`` block every job of the sweeps composed (its .hydra/config.yaml); one table needs one."""
    configs = [_job_config(job) for d in sweep_dirs for job in _jobs(d)]
    blocks = [config.get("ablation") for config in configs if config]
    if any(b != blocks[0] for b in blocks):
        raise SystemExit(
            "sweep_summary: the sweeps ran different ablation presets (ablation: in .hydra/config.yaml); "
            "--ablation NAME tabulates them under one"
        )
    return blocks[0] if blocks else None


def preset(name: str) -> tuple[dict[str, Any], list[str]]:
    """The ``ablation`` block of ``conf/ablation/<name>.yaml`` and the rows (values of its key) that it sweeps."""
    path = CONF_DIR / "ablation" / f"{name}.yaml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise SystemExit(f"sweep_summary: --ablation {name}: no preset {path} (known: {known})")
    cfg = yaml.safe_load(path.read_text())
    block = cfg["ablation"]
    return block, str(cfg["hydra"]["sweeper"]["params"][block["key"]]).split(",")


def config_differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """The dotted keys at which two configs differ."""
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [] if a == b else [prefix.rstrip(".") or "<root>"]
    return [d for k in sorted({*a, *b}, key=str) for d in config_differences(a.get(k), b.get(k), f"{prefix}{k}.")]


def check_one_model_per_row(jobs: dict[str, Path], rows: list[dict[str, Any]], swept: list[str]) -> None:
    """Refuse a row whose replicas are not one model: their configs must agree apart from the replica keys and
    the ablation block (a job trained under another table's preset counts; one trained otherwise does not)."""
    first: dict[tuple, tuple[str, dict[str, Any]]] = {}
    for row in rows:
        setting = tuple(row.get(k) for k in swept if k not in NOT_A_ROW)
        config = {k: v for k, v in _job_config(jobs[str(row["job"])]).items() if k not in NOT_A_ROW}
        name, reference = first.setdefault(setting, (str(row["job"]), config))
        differ = config_differences(reference, config)
        if differ:
            raise SystemExit(
                f"sweep_summary: jobs {name} and {row['job']} are one row of the table but differ in "
                f"{', '.join(differ)} (.hydra/config.yaml): not replicas of one model"
            )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Tabulate one or more Hydra sweeps as one (summary + ablation.md).")
    parser.add_argument("out", type=Path, help="directory for summary.md, summary.csv and ablation.md")
    parser.add_argument("sweeps", type=Path, nargs="+", help="sweep dirs (hydra.sweep.dir) whose jobs are tabulated")
    parser.add_argument(
        "--ablation", metavar="NAME", help="tabulate under conf/ablation/NAME.yaml, taking the rows it names"
    )
    args = parser.parse_args(argv)
    for sweep in args.sweeps:
        if not sweep.is_dir() or not _jobs(sweep):
            raise SystemExit(f"sweep_summary: {sweep} is not a sweep dir (no numbered job directories)")
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = {str(name): job for name, job in _named_jobs(args.sweeps)}
    if args.ablation is None:
        ablation, names = _recorded_ablation(args.sweeps), None
    else:
        ablation, names = preset(args.ablation)
    rows, swept = collect_runs(*args.sweeps, keep=(ablation["key"],) if ablation else ())
    if names is not None:
        key, order = ablation["key"], {_parsed(n): i for i, n in enumerate(names)}
        taken = sorted((r for r in rows if _parsed(r.get(key)) in order), key=lambda r: order[_parsed(r[key])])
        kept = {r["job"] for r in taken}
        left = [str(r["job"]) for r in rows if r["job"] not in kept]
        if left:
            print(f"sweep_summary: not rows of {args.ablation} ({key} not in {','.join(names)}): {', '.join(left)}")
        rows = taken
    check_one_model_per_row(jobs, rows, swept)
    summarise(args.out, args.sweeps, ablation, rows, swept)


if __name__ == "__main__":
    main()
