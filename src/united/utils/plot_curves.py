"""Learning curves of a run: validation PDMS, detection mAP and map mAP per epoch (and the training loss), read
from the CSV logger's ``metrics.csv`` and drawn into one PNG.

    python -m united.utils.plot_curves <run_dir> [--out curves.png]

``<run_dir>`` is a run's Hydra output directory (the CSV logger writes ``<run_dir>/csv/version_N/metrics.csv``; the
newest version is read) or a ``metrics.csv`` itself. Validation rows exist for the epochs the trainer validated
(``trainer.check_val_every_n_epoch=1`` validates every epoch; the CPU default validates once, at the end).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

CURVES = (
    ("val/pdms", "val PDMS"),
    ("val/epdms", "val EPDMS"),
    ("val/det/mAP", "val detection mAP"),
    ("val/map/mAP", "val map mAP"),
    ("train/loss_epoch", "train loss (epoch mean)"),
)


def find_metrics_csv(path: Path) -> Path:
    """The CSV logger's metrics file of a run directory (newest version), or ``path`` when it is that file."""
    if path.is_file():
        return path
    found = sorted(path.glob("csv/version_*/metrics.csv"), key=lambda p: int(p.parent.name.split("_")[-1]))
    if not found:
        raise FileNotFoundError(
            f"plot_curves: no csv/version_*/metrics.csv under {path} (was the run logged with logger=csv, the default?)"
        )
    return found[-1]


def read_curves(metrics_csv: Path) -> dict[str, list[tuple[int, float]]]:
    """key -> [(epoch, value)] for every CURVES key the file holds, one point per epoch (the last row wins)."""
    with open(metrics_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and "epoch" not in rows[0]:
        raise ValueError(f"plot_curves: {metrics_csv} has no 'epoch' column (not a Lightning CSVLogger file)")
    curves: dict[str, dict[int, float]] = {}
    for row in rows:
        for key, _ in CURVES:
            value = row.get(key, "")
            if value not in ("", None) and row["epoch"] not in ("", None):
                curves.setdefault(key, {})[int(float(row["epoch"]))] = float(value)
    return {k: sorted(v.items()) for k, v in curves.items()}


def plot(curves: dict[str, list[tuple[int, float]]], out: Path, title: str = "") -> Path:
    """One panel per curve present, epochs on the x axis."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    shown = [(k, label) for k, label in CURVES if curves.get(k)]
    if not shown:
        raise ValueError(f"plot_curves: none of {[k for k, _ in CURVES]} was logged")
    cols = min(len(shown), 2)
    rows = math.ceil(len(shown) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.2 * rows), squeeze=False)
    for ax, (key, label) in zip(axes.flat, shown):
        epochs, values = zip(*curves[key])
        ax.plot(epochs, values, marker="o")
        ax.set_title(label)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(shown) :]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, help="a run's output directory or its metrics.csv")
    p.add_argument("--out", type=Path, default=None, help="PNG path (default: <run_dir>/curves.png)")
    args = p.parse_args(argv)
    metrics_csv = find_metrics_csv(args.run_dir)
    out = args.out or (args.run_dir if args.run_dir.is_dir() else args.run_dir.parent) / "curves.png"
    plot(read_curves(metrics_csv), out, title=str(args.run_dir))
    print(out)
    return out


if __name__ == "__main__":
    main()
