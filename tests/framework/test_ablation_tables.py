"""The paper's ablation tables as sweeps (``conf/ablation``): each preset composes and names the paper's rows
it sweeps, replicas (seeds / checkpoints) are averaged with their spread, and a real inference sweep writes the
table through Hydra's callback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from tests.conftest import CONF, ROOT, tiny_overrides
from united.utils.sweep_summary import ablation_table, collect_runs, config_differences, main

PRESETS = sorted(p.stem for p in (CONF / "ablation").glob("*.yaml"))
INFERENCE_ONLY = {"table6", "table_s3", "table_s4"}  # evaluated on trained checkpoints with united.eval


@pytest.mark.parametrize("preset", PRESETS)
def test_preset_sweeps_the_rows_it_compares_with_the_paper(preset):
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("eval" if preset in INFERENCE_ONLY else "train", [f"ablation={preset}"], return_hydra_config=True)
    params = {k: str(v).split(",") for k, v in cfg.hydra.sweeper.params.items()}
    key = cfg.ablation.key
    assert key in params, f"{preset}: ablation.key {key} is not swept"
    assert set(cfg.ablation.paper) <= set(params[key]), f"{preset}: paper rows that the sweep never runs"
    if key == "paradigm":
        assert all((CONF / "paradigm" / f"{name}.yaml").exists() for name in params[key])
    if preset not in INFERENCE_ONLY:
        assert len(params["seed"]) >= 2 and cfg.ablation.split == "test"
    GlobalHydra.instance().clear()


@pytest.mark.parametrize("preset", PRESETS)
def test_preset_composes_with_the_experiment_its_command_names(preset):
    """The command in each preset's header (``+experiment=... ablation=...``) composes as written."""
    command = next(line for line in (CONF / "ablation" / f"{preset}.yaml").read_text().splitlines() if "-m " in line)
    entry, overrides = command.split("python -m united.")[1].split(" -m ")
    overrides = [o for o in overrides.split() if not o.startswith("ckpt_path=")]
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose(entry.strip(), overrides)
    assert cfg.ablation.name and "study" in cfg.tags
    GlobalHydra.instance().clear()


def fake_sweep(
    tmp_path: Path,
    jobs: list[tuple[dict[str, str], dict[str, float] | None]],
    ablation: dict | None = None,
    config: dict | None = None,
) -> Path:
    for i, (overrides, metrics) in enumerate(jobs):
        job = tmp_path / str(i)
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"{k}={v}" for k, v in overrides.items()]))
        recorded = {"seed": overrides.get("seed", 0), "ablation": ablation, **(config or {})}
        (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(recorded))
        if metrics is not None:
            (job / "metrics.json").write_text(json.dumps(metrics))
    return tmp_path


def test_replicas_are_averaged_with_their_spread_and_failures_counted(tmp_path):
    sweep = fake_sweep(
        tmp_path,
        [
            ({"paradigm": "t4_id0", "seed": "0"}, {"test/pdms": 0.80, "test/det/mAP": 0.1}),
            ({"paradigm": "t4_id0", "seed": "1"}, {"test/pdms": 0.90, "test/det/mAP": 0.3}),
            ({"paradigm": "unitd", "seed": "0"}, {"test/pdms": 0.70, "test/det/mAP": 0.5}),
            ({"paradigm": "unitd", "seed": "1"}, None),  # a job that died before writing metrics.json
        ],
    )
    rows, swept = collect_runs(sweep)
    table = ablation_table(
        rows, swept, {"name": "T", "split": "test", "key": "paradigm", "paper": {"unitd": {"pdms": 90.2}}}
    )
    lines = [line for line in table.splitlines() if line.startswith("| t4_id0") or line.startswith("| unitd")]
    assert lines[0] == "| t4_id0 | 2 | 85.00 ± 7.07 | 0.200 ± 0.141 |  |"
    assert lines[1] == "| unitd | 1 (1 failed) | 70.00 ± 0.00 | 0.500 ± 0.000 | 90.2 |"
    assert "seed" not in table.splitlines()[2]  # replicas are averaged, not columns


@pytest.mark.parametrize(
    ("key", "recorded", "paper"),
    [("ars.enabled", ["False", "True"], ["false", "true"]), ("ars.planning", ["0", "0.5"], ["0", "0.50"])],
)
def test_paper_rows_are_matched_by_value_as_hydra_records_the_override(tmp_path, key, recorded, paper):
    """Hydra writes a swept ``false`` into the job's overrides as ``False``: the paper's row must still be found."""
    sweep = fake_sweep(tmp_path, [({key: v, "ckpt_path": "a"}, {"test/pdms": 0.5}) for v in recorded])
    rows, swept = collect_runs(sweep)
    table = ablation_table(
        rows,
        swept,
        {"name": "T", "split": "test", "key": key, "paper": {p: {"pdms": 80.0 + i} for i, p in enumerate(paper)}},
    )
    lines = [line for line in table.splitlines() if line.startswith(tuple(f"| {v} |" for v in recorded))]
    assert [line.rsplit("|", 2)[1].strip() for line in lines] == ["80.0", "81.0"]


TABLE = {"name": "T", "split": "test", "key": "paradigm", "paper": {"unitd": {"pdms": 90.2}}}


def test_sweeps_run_one_seed_each_are_tabulated_as_one(tmp_path):
    """A table split into one ``-m`` command per seed (side by side, or one per machine) is averaged over all."""
    pdms = [{"t4_id0": 0.80, "unitd": 0.70}, {"t4_id0": 0.90, "unitd": 0.74}]  # per seed
    sweeps = [
        fake_sweep(
            tmp_path / f"s{s}", [({"paradigm": p, "seed": str(s)}, {"test/pdms": v}) for p, v in row.items()], TABLE
        )
        for s, row in enumerate(pdms)
    ]
    main([str(tmp_path / "all"), *map(str, sweeps)])
    table = (tmp_path / "all" / "ablation.md").read_text()
    assert "| t4_id0 | 2 | 85.00 ± 7.07 |  |" in table and "| unitd | 2 | 72.00 ± 2.83 | 90.2 |" in table
    assert "| s1/0 |" in (tmp_path / "all" / "summary.md").read_text()  # each job named by its sweep


def test_sweeps_of_different_ablations_are_refused(tmp_path):
    a = fake_sweep(tmp_path / "a", [({"paradigm": "unitd", "seed": "0"}, {"test/pdms": 0.7})], TABLE)
    b = fake_sweep(tmp_path / "b", [({"paradigm": "unitd", "seed": "1"}, {"test/pdms": 0.7})], {**TABLE, "name": "U"})
    with pytest.raises(SystemExit, match="different ablation presets"):
        main([str(tmp_path / "all"), str(a), str(b)])
    with pytest.raises(SystemExit, match="is not a sweep dir"):
        main([str(tmp_path / "all"), str(tmp_path / "missing")])


def table_preset(name: str) -> dict:
    return yaml.safe_load((CONF / "ablation" / f"{name}.yaml").read_text())["ablation"]


def test_rows_two_tables_share_are_trained_once(tmp_path, capsys):
    """Table 5 tabulated from a Table 4 sweep (its IDs 1 and 4 are Table 4's t4_id2 and unitd) and a sweep of the
    rows only Table 5 has; Table 4's other rows are left out, and said to be."""
    t4, t5 = table_preset("table4"), table_preset("table5")
    jobs4 = [
        ({"paradigm": p, "seed": str(s), "ablation": "table4"}, {"test/pdms": v + s / 100})
        for s in (0, 1)
        for p, v in {"t4_id0": 0.6, "t4_id2": 0.7, "unitd": 0.8}.items()
    ]
    jobs5 = [
        ({"paradigm": "t5_id0", "seed": str(s), "ablation": "table5"}, {"test/pdms": 0.5 + s / 100}) for s in (0, 1)
    ]
    a = fake_sweep(tmp_path / "t4", jobs4, t4)
    b = fake_sweep(tmp_path / "t5", jobs5, t5)
    with pytest.raises(SystemExit, match="different ablation presets"):
        main([str(tmp_path / "mixed"), str(a), str(b)])
    main([str(tmp_path / "all"), str(a), str(b), "--ablation", "table5"])
    table = (tmp_path / "all" / "ablation.md").read_text()
    assert table.startswith(f"### {t5['name']}") and "t4_id0" not in table
    assert "| t4_id2 | 2 | 70.50 ± 0.71 | 88.5 |" in table  # Table 5's paper row for ID 1
    assert "| t5_id0 | 2 | 50.50 ± 0.71 | 88.2 |" in table and "| unitd | 2 | 80.50 ± 0.71 | 90.2 |" in table
    assert [line.split(" | ")[0] for line in table.splitlines()[4:]] == ["| t5_id0", "| t4_id2", "| unitd"]  # its order
    assert "not rows of table5 (paradigm not in" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no preset"):
        main([str(tmp_path / "all"), str(a), "--ablation", "table9"])


TABLES = ("table4", "table5")


@pytest.mark.parametrize("row", ["t4_id2", "unitd"])
def test_the_rows_tables_4_and_5_share_are_one_model(row):
    """What makes the reuse above sound: each shared row composes to the same config under both presets."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        t4, t5 = (OmegaConf.to_container(compose("train", [f"ablation={t}", f"paradigm={row}"])) for t in TABLES)
    GlobalHydra.instance().clear()
    assert t4.pop("ablation")["name"] != t5.pop("ablation")["name"]
    assert config_differences(t4, t5) == []


def test_replicas_of_a_row_must_be_one_model(tmp_path):
    """Two seeds of one row trained with different settings are no mean ± std of one model: refused, naming the
    setting; the seed and the ablation block may differ."""
    a = fake_sweep(
        tmp_path / "a", [({"paradigm": "unitd", "seed": "0"}, {"test/pdms": 0.7})], TABLE, {"model": {"lr": 1e-3}}
    )
    b = fake_sweep(
        tmp_path / "b", [({"paradigm": "unitd", "seed": "1"}, {"test/pdms": 0.8})], TABLE, {"model": {"lr": 4e-4}}
    )
    with pytest.raises(SystemExit, match=r"jobs a/0 and b/0 are one row .* differ in model.lr"):
        main([str(tmp_path / "all"), str(a), str(b)])
    c = fake_sweep(
        tmp_path / "c", [({"paradigm": "unitd", "seed": "2"}, {"test/pdms": 0.9})], TABLE, {"model": {"lr": 1e-3}}
    )
    main([str(tmp_path / "ok"), str(a), str(c)])
    assert "| unitd | 2 | 80.00 ± 14.14 | 90.2 |" in (tmp_path / "ok" / "ablation.md").read_text()


def test_inference_sweep_on_a_checkpoint_writes_the_table(trained_run, tiny_world, tmp_path):
    cfg, _ = trained_run
    ckpt = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    sweep = tmp_path / "s3"
    args = ["-m", "ablation=table_s3", f"ckpt_path={ckpt}", "diffusion.inference_steps=1,2", "split=val"]
    args += [f"hydra.sweep.dir={sweep}", *tiny_overrides(tiny_world, tmp_path)]
    proc = subprocess.run(
        [sys.executable, "-m", "united.eval", *args],
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = (sweep / "ablation.md").read_text()
    pdms = [json.loads((sweep / str(j) / "metrics.json").read_text())["val/pdms"] for j in (0, 1)]
    assert f"| 1 | 1 | {100 * pdms[0]:.2f} ± 0.00 |" in table and table.rstrip().endswith("|")
    assert "89.57" in table and "90.23" in table  # the paper's PDMS for 1 and 2 steps beside ours
