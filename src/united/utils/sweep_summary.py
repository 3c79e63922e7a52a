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


def collect_runs(sweep_dir: Path) -> list[dict[str, Any]]:
    """One row per job: its overrides plus its final metrics (jobs without metrics.json are reported as failed)."""
    rows = []
    for job_dir in sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name)):
        overrides_file = job_dir / ".hydra" / "overrides.yaml"
        overrides = overrides_file.read_text().strip().splitlines() if overrides_file.exists() else []
        row: dict[str, Any] = {"job": int(job_dir.name),
                               "overrides": " ".join(o.lstrip("- ").strip() for o in overrides)}
        metrics_file = job_dir / "metrics.json"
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
