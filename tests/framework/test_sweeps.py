"""Real Hydra multiruns and DDP, through the command line users type (subprocesses)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

from tests.conftest import ROOT, tiny_overrides


def run_cli(args: list[str], timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "united.train", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def test_multirun_sweep_writes_summary(tiny_world, tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = run_cli(
        [
            "-m",
            "diffusion.inference_steps=1,2",
            "debug=fdr",
            f"hydra.sweep.dir={sweep_dir}",
            *tiny_overrides(tiny_world, tmp_path),
        ]
    )
    rows = list(csv.DictReader((sweep_dir / "summary.csv").open()))
    assert [r["diffusion.inference_steps"] for r in rows] == ["1", "2"]
    assert "debug" not in rows[0]  # only the swept options become columns
    for job, row in enumerate(rows):
        metrics = json.loads((sweep_dir / str(job) / "metrics.json").read_text())
        assert float(row["val/pdms"]) == metrics["val/pdms"]
    table = (sweep_dir / "summary.md").read_text()
    assert "val/pdms" in table and table.count("\n") == 4  # header, rule, two runs
    assert str(sweep_dir / "summary.md") in proc.stdout


def test_ddp_two_cpu_processes(tiny_world, tmp_path):
    """DDP over gloo with 2 processes: training syncs gradients, evaluation splits whole scenes across ranks."""
    out = tmp_path / "ddp"
    run_cli(
        [
            "trainer=ddp_cpu",
            "debug=fdr",
            f"hydra.run.dir={out}",
            *tiny_overrides(tiny_world, tmp_path),
            "data.splits={train: train, val: train, test: train}",
        ]
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert 0.0 <= metrics["val/pdms"] <= 1.0 and "val/det/mAP" in metrics
