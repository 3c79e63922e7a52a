"""A Hydra callback that tabulates every run of a multirun: ``summary.csv`` and ``summary.md`` in the sweep dir.

Each job writes ``metrics.json`` (final metrics) into its own output directory; this callback reads them
after the sweep, so the ablation tables of the paper come out of one ``-m`` command."""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

log = logging.getLogger(__name__)


def _overrides(job_dir: Path) -> dict[str, str]:
    path = job_dir / ".hydra" / "overrides.yaml"
    lines = path.read_text().splitlines() if path.exists() else []
    pairs = [line.lstrip("- ").strip().strip("'\"") for line in lines if line.strip().startswith("-")]
    return dict(p.split("=", 1) for p in pairs if "=" in p)


def collect_runs(sweep_dir: Path) -> list[dict[str, Any]]:
    """One row per job: the overrides that vary across the sweep, then its final metrics (a job without
    metrics.json is reported as failed, never dropped)."""
    jobs = sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))
    overrides = [_overrides(job) for job in jobs]
    keys = sorted({k for o in overrides for k in o})
    swept = [k for k in keys if len({o.get(k) for o in overrides}) > 1] or keys
    rows = []
    for job, over in zip(jobs, overrides):
        row: dict[str, Any] = {"job": int(job.name), **{k: over.get(k) for k in swept}}
        metrics_file = job / "metrics.json"
        if metrics_file.exists():
            row.update(json.loads(metrics_file.read_text()))
        else:
            row["status"] = "failed (no metrics.json)"
        rows.append(row)
    return rows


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


class SweepSummary(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if not sweep_dir.exists():
            return
        csv_path, md_path = write_summary(sweep_dir, collect_runs(sweep_dir))
        log.info("Sweep summary: %s and %s", md_path, csv_path)
        print(f"Sweep summary written to {md_path}")
