"""What a run leaves behind: ``metrics.json`` in the Hydra output directory and a printed table."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def to_float_dict(metrics: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for key, value in metrics.items():
        value = value.item() if hasattr(value, "item") else value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = float(value)
    return out


def write_metrics(output_dir: str | Path, metrics: Mapping[str, Any]) -> Path:
    path = Path(output_dir) / "metrics.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_float_dict(metrics), indent=2, sort_keys=True) + "\n")
    return path


def format_table(columns: Mapping[str, Mapping[str, float]], keys: list[str] | None = None) -> str:
    """Markdown table: one row per metric key, one column per planner/model."""
    names = list(columns)
    if keys is None:
        keys = sorted({k for col in columns.values() for k in col})

    def cell(v: float | None) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4f}"

    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    lines += [f"| {k} | " + " | ".join(cell(columns[n].get(k)) for n in names) + " |" for k in keys]
    return "\n".join(lines)
