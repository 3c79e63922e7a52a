"""python -m united.utils.plot_curves: per-epoch validation curves from the CSV logger's file into a PNG."""

import pytest

from united.utils.plot_curves import find_metrics_csv, main, read_curves

# Lightning CSVLogger layout: one row per logging call, blanks where a key was not logged
ROWS = """epoch,step,train/loss_epoch,train/loss_step,val/det/mAP,val/map/mAP,val/pdms
0,9,,5.0,,,
0,10,4.0,,,,
0,10,,,0.01,0.05,0.60
1,19,,3.0,,,
1,20,3.5,,,,
1,20,,,0.10,0.20,0.70
"""


def write_run(tmp_path, versions=(0, 1)):
    for v in versions:
        d = tmp_path / "csv" / f"version_{v}"
        d.mkdir(parents=True)
        (d / "metrics.csv").write_text(ROWS if v == max(versions) else "epoch,step\n")
    return tmp_path


def test_curves_per_epoch_from_the_newest_version_into_a_png(tmp_path):
    run = write_run(tmp_path, versions=(0, 2, 10))
    assert find_metrics_csv(run).parent.name == "version_10"  # numeric, not lexical, order
    curves = read_curves(find_metrics_csv(run))
    assert curves["val/pdms"] == [(0, 0.60), (1, 0.70)]
    assert curves["val/det/mAP"] == [(0, 0.01), (1, 0.10)] and curves["val/map/mAP"] == [(0, 0.05), (1, 0.20)]
    assert curves["train/loss_epoch"] == [(0, 4.0), (1, 3.5)]
    out = main([str(run)])
    assert out == run / "curves.png" and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_without_csv_logs_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="csv/version_"):
        main([str(tmp_path)])
