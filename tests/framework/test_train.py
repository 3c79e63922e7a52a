"""Train / eval entry points on the tiny synthetic world and on tiny real-format fixtures."""

from __future__ import annotations

import csv
import itertools
import json
import math
import pickle
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.trainer.states import TrainerFn

from tests.agents import navsim_standins
from tests.conftest import ROOT, compose_cfg, tiny_overrides
from tests.fixtures import b2d_fixture, navsim_fixture, nuscenes_fixture
from united.eval import evaluate
from united.runtime import DatasetUnavailableError, RunDirectoryError, build_datamodule, build_trainer
from united.train import train
from united.utils.callbacks import LastCheckpoint
from united.utils.checkpoint import CheckpointMismatchError, load_checkpoint


def test_default_fast_dev_run(make_cfg):
    metrics = train(make_cfg("train", ["debug=fdr"]))
    assert math.isfinite(metrics["train/loss_step"])
    for key in ("val/pdms", "val/nc", "val/dac", "val/ep", "val/det/mAP", "val/map/mAP", "val/openloop/l2_avg_3s"):
        assert key in metrics and math.isfinite(metrics[key]), key


def test_default_run_writes_metrics_checkpoint_and_baselines(trained_run):
    cfg, returned = trained_run
    out = Path(cfg.paths.output_dir)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == pytest.approx(returned, nan_ok=True)
    assert {"val/pdms", "test/pdms", "baseline/expert/pdms", "baseline/constant_velocity/pdms"} <= set(metrics)
    assert all(0.0 <= metrics[f"baseline/{name}/pdms"] <= 1.0 for name in ("constant_velocity", "expert"))
    system, stored = load_checkpoint(out / "checkpoints" / "last.ckpt")
    assert stored.paradigm.name == "unitd" and stored.data.image_hw == [32, 64]
    assert all(torch.isfinite(p).all() for p in system.parameters())


def test_validation_scheduled_after_the_last_epoch_still_runs(make_cfg):
    """The CPU default validates every 3rd epoch; a fit that ends before a scheduled validation is still validated."""
    metrics = train(make_cfg("train", ["trainer.check_val_every_n_epoch=2", "baselines=[]", "test=false"]))
    assert 0.0 <= metrics["val/pdms"] <= 1.0 and math.isfinite(metrics["val/openloop/l2_avg_3s"])


def test_report_prints_table_next_to_baselines(make_cfg, capsys):
    from united.train import report

    cfg = make_cfg("train", ["baselines=[constant_velocity]"])
    datamodule = build_datamodule(cfg, stage="validate")
    report(cfg, {"val/pdms": 0.5, "val/nc": 1.0}, datamodule)
    printed = capsys.readouterr().out
    assert "| pdms | 0.5000 |" in printed and "constant_velocity" in printed
    assert str(Path(cfg.paths.output_dir) / "metrics.json") in printed


def test_eval_of_a_checkpoint_prints_what_its_training_run_printed(trained_run, make_cfg):
    """The validation noise does not depend on where training left the generator (the run validated its last
    epoch's weights, which last.ckpt holds)."""
    cfg, trained = trained_run
    ckpt = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    scored = evaluate(make_cfg("eval", [f"ckpt_path={ckpt}"], out="rescore"))
    keys = sorted(k for k in trained if k.startswith("val/"))
    assert "val/openloop/l2_avg" in keys
    assert {k: scored[k] for k in keys} == pytest.approx({k: trained[k] for k in keys}, rel=0, abs=0, nan_ok=True)


def test_eval_checkpoint_and_baseline_agent(trained_run, make_cfg, monkeypatch):
    ckpt = Path(trained_run[0].paths.output_dir) / "checkpoints" / "last.ckpt"
    eval_cfg = make_cfg("eval", [f"ckpt_path={ckpt}", "submission=true"], out="eval")
    metrics = evaluate(eval_cfg)
    assert 0.0 <= metrics["val/pdms"] <= 1.0
    navsim_standins.install(monkeypatch)  # the submission holds navsim's own Trajectory objects
    with open(Path(eval_cfg.paths.output_dir) / "submission.pkl", "rb") as fh:
        (plans,) = pickle.load(fh)["predictions"]
    assert len(plans) > 0 and all(p.poses.shape == (8, 3) for p in plans.values())
    scores = {
        name: evaluate(make_cfg("eval", [f"agent={name}"], out=name))["val/pdms"]
        for name in ("expert", "constant_velocity", "stationary")
    }
    # which baseline wins depends on the tiny world's one val scene; the ordering over many scenes is
    # benchmarks/bench_synthetic.py's; here: three distinct planners were scored
    assert all(0.0 <= v <= 1.0 for v in scores.values()) and len(set(scores.values())) == 3, scores
    with pytest.raises(CheckpointMismatchError, match="paradigm"):
        evaluate(make_cfg("eval", [f"ckpt_path={ckpt}", "paradigm=t5_id2"], out="bad"))


# ------------------------------------------------------------------ crash-safe, deterministic training
QUICK = [
    "test=false",
    "baselines=[]",
    "trainer.limit_val_batches=0",
    "callbacks.model_checkpoint.monitor=null",
    "trainer.max_epochs=3",
]  # 3 epochs of 2 steps


def _weights(run_dir) -> dict:
    return torch.load(Path(run_dir) / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def straight(tiny_world, tmp_path_factory) -> dict:
    """The weights after an uninterrupted run of QUICK, which the interrupted and resumed runs must reproduce."""
    tmp = tmp_path_factory.mktemp("straight")
    cfg = compose_cfg("train", tiny_overrides(tiny_world, tmp) + QUICK, tmp / "run")
    train(cfg)
    return _weights(cfg.paths.output_dir)


def test_trained_twice_the_weights_are_bit_identical_with_or_without_validation(straight, make_cfg):
    """Trained again, validated every epoch this time: validation draws its start noise from its own seeded
    generator and leaves the training's draws alone, so the curves of ``check_val_every_n_epoch=1`` cost time,
    never a different model (a change of either kind breaks the equality)."""
    cfg = make_cfg("train", [*QUICK, "trainer.limit_val_batches=2", "trainer.check_val_every_n_epoch=1"])
    assert cfg.trainer.deterministic  # threaded index_put_ accumulation in CPU backward passes differs otherwise
    train(cfg)
    rows = csv.DictReader((Path(cfg.paths.output_dir) / "csv" / "version_0" / "metrics.csv").open())
    assert sum(bool(r["val/pdms"]) for r in rows) == 3  # validated after each of the 3 epochs
    assert _same(straight, _weights(cfg.paths.output_dir))


def test_last_ckpt_holds_the_final_step_when_the_metric_stops_improving(make_cfg):
    """With the monitored value best at epoch 0 (epoch, mode=min), Lightning's save_last stopped at step 2 of 6."""
    cfg = make_cfg("train", [*QUICK, "callbacks.model_checkpoint.monitor=epoch", "callbacks.model_checkpoint.mode=min"])
    train(cfg)
    checkpoints = Path(cfg.paths.output_dir) / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir()) == ["epoch_000.ckpt", "last.ckpt"]
    assert torch.load(checkpoints / "last.ckpt", weights_only=True)["global_step"] == 6


def _interrupted(
    tiny_world, tmp_path, sig: str, step: int, extra: tuple[str, ...] = ()
) -> tuple[subprocess.CompletedProcess, Path]:
    """``python -m united.train`` on QUICK + ``extra``, sent ``sig`` as training step ``step`` starts."""
    run = tmp_path / "interrupted"
    overrides = (
        tiny_overrides(tiny_world, tmp_path)
        + QUICK
        + [
            *extra,
            "+callbacks.signal._target_=tests.helpers.callbacks.SignalAtStep",
            f"+callbacks.signal.step={step}",
            f"+callbacks.signal.sig={sig}",
            "trainer.enable_progress_bar=false",
            f"hydra.run.dir={run}",
        ]
    )
    proc = subprocess.run(
        [sys.executable, "-m", "united.train", *overrides], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    return proc, run / "checkpoints" / "last.ckpt"


def _resume(make_cfg, last: Path, extra: tuple[str, ...] = ()) -> dict:
    """Resume from ``last``; the resumed run must log only the steps after the interruption (it really resumed)."""
    interrupted_at = torch.load(last, weights_only=True)["global_step"]
    resumed = make_cfg("train", [*QUICK, *extra, f"ckpt_path={last}"], out="resumed")
    train(resumed)
    out = Path(resumed.paths.output_dir)
    steps = [int(r["step"]) for r in csv.DictReader((out / "csv" / "version_0" / "metrics.csv").open()) if r["step"]]
    assert interrupted_at > 0 and min(steps) >= interrupted_at, (interrupted_at, steps)
    return _weights(out)


@pytest.mark.parametrize(
    "extra,saved_at",
    [  # without workers, the Ctrl-C test below resumes from an epoch end
        (("data.num_workers=2",), 2),  # the resumed epoch 1 used to be trained in the order of epoch 0
        (("data.num_workers=2", "callbacks.last_checkpoint.every_n_train_steps=3"), 3),  # after batch 0 of epoch 1
    ],
    ids=["epoch end, 2 workers", "mid-epoch, 2 workers"],
)
def test_killed_after_the_first_checkpoint_the_resumed_run_matches(
    straight, tiny_world, tmp_path, make_cfg, extra, saved_at
):
    proc, last = _interrupted(tiny_world, tmp_path, "SIGKILL", step=3, extra=extra)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    assert torch.load(last, weights_only=True)["global_step"] == saved_at
    assert not last.with_name("last.ckpt.tmp").exists()
    assert _same(straight, _resume(make_cfg, last, extra)), "resumed training diverged from the uninterrupted run"


def _order(loader, epoch: int, batches: int | None = None) -> list[int]:
    """Sample indices of ``batches`` batches (all: None) of the loader's pass over ``epoch``, its epoch set after its
    iterator is made, as Lightning does."""
    pass_ = iter(loader)
    loader.sampler.set_epoch(epoch)
    return [int(i) for batch in itertools.islice(pass_, batches) for i in batch["sample_index"]]


def test_the_train_loader_follows_the_epoch_set_after_its_iterator_and_resumes_mid_epoch(make_cfg):
    """With workers, the indices were drawn when the iterator was made, before Lightning's set_epoch."""
    cfg = make_cfg("train", ["data.num_workers=2"])
    datamodule = build_datamodule(cfg)
    loader = datamodule.train_dataloader()
    loader.sampler.set_epoch(1)
    epoch_1 = [i for _, i in loader.sampler]
    assert _order(loader, 1) == epoch_1 != _order(loader, 0)
    seen = _order(loader, 1, batches=2)
    state = datamodule.state_dict()
    assert state == {"train_position": [1, 2]}
    resumed = build_datamodule(cfg)
    resumed.load_state_dict(state)
    loader = resumed.train_dataloader()
    assert seen + _order(loader, 1) == epoch_1
    assert _order(loader, 1) == epoch_1  # the skip applies to the resumed pass only


def test_a_samples_augmentation_depends_on_its_epoch_not_on_the_workers_or_a_resume(make_cfg):
    def images(workers: int, epoch: int, state: dict | None = None) -> dict[int, torch.Tensor]:
        datamodule = build_datamodule(make_cfg("train", ["data.augment=true", f"data.num_workers={workers}"]))
        datamodule.load_state_dict(state or {})
        loader = datamodule.train_dataloader()
        pass_ = iter(loader)
        loader.sampler.set_epoch(epoch)
        return {int(i): img for batch in pass_ for i, img in zip(batch["sample_index"], batch["img"])}

    plain, workers = images(0, 1), images(2, 1)
    assert plain.keys() == workers.keys() and all(torch.equal(plain[i], workers[i]) for i in plain)
    resumed = images(2, 1, {"train_position": [1, 2]})
    assert 0 < len(resumed) < len(plain) and all(torch.equal(resumed[i], plain[i]) for i in resumed)
    other_epoch = images(0, 2)
    assert not any(torch.equal(other_epoch[i], plain[i]) for i in plain)


def test_ctrl_c_finishes_the_step_saves_and_says_where(straight, tiny_world, tmp_path, make_cfg):
    proc, last = _interrupted(tiny_world, tmp_path, "SIGINT", step=3)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert f"Ctrl-C: the training state at step 4 is saved in {last}" in proc.stdout
    assert torch.load(last, weights_only=True)["global_step"] == 4  # the step under way when Ctrl-C came
    assert _same(straight, _resume(make_cfg, last)), "resumed training diverged from the uninterrupted run"


def test_sigterm_saves_and_says_where(tiny_world, tmp_path):
    proc, last = _interrupted(tiny_world, tmp_path, "SIGTERM", step=1)
    assert f"SIGTERM: the training state at step 2 is saved in {last}" in proc.stdout, proc.stderr[-2000:]
    assert torch.load(last, weights_only=True)["global_step"] == 2


def test_an_interrupt_before_the_first_step_says_nothing_was_saved(tmp_path, capsys):
    callback = LastCheckpoint(tmp_path / "checkpoints")
    trainer = SimpleNamespace(state=SimpleNamespace(fn=TrainerFn.FITTING), global_step=0, is_global_zero=True)
    callback.on_exception(trainer, None, KeyboardInterrupt())
    assert "Ctrl-C: no training step completed, nothing saved" in capsys.readouterr().out
    assert not (tmp_path / "checkpoints").exists()
    with pytest.raises(ValueError, match=r"every_n_train_steps must be a positive integer or null, got 0"):
        LastCheckpoint(tmp_path, every_n_train_steps=0)


def test_a_run_dir_holding_another_run_is_refused_unless_resumed_or_overwritten(make_cfg):
    first = make_cfg("train", [*QUICK, "trainer.max_epochs=1"])
    train(first)
    out = Path(first.paths.output_dir)
    with pytest.raises(RunDirectoryError, match=rf"(?s){out} already holds another run.*overwrite=true"):
        train(make_cfg("train", [*QUICK, "trainer.max_epochs=1", "trainer.limit_train_batches=1"]))
    assert torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 2  # untouched
    train(make_cfg("train", [*QUICK, "trainer.max_epochs=2", f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}"]))
    assert torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 4
    train(make_cfg("train", [*QUICK, "trainer.max_epochs=1", "trainer.limit_train_batches=1", "overwrite=true"]))
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["epoch_000.ckpt", "last.ckpt"]
    assert torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 1


def test_progress_bar_can_be_switched_off(make_cfg):
    trainer = build_trainer(make_cfg("train", ["trainer.enable_progress_bar=false"]))
    assert trainer.progress_bar_callback is None


def test_nan_loss_stops_with_step_and_term(make_cfg, monkeypatch):
    from united.model.united import UniTeD

    original = UniTeD.forward

    def poisoned(self, batch):
        losses = original(self, batch)
        losses["map/pts"] = losses["map/pts"] * float("nan")
        return losses

    monkeypatch.setattr(UniTeD, "forward", poisoned)
    with pytest.raises(FloatingPointError, match=r"step 0: map/pts=nan"):
        train(make_cfg("train", ["debug=fdr"]))


# ------------------------------------------------------------------ the paper experiments on real-format fixtures
def _real(tmp_path: Path, name: str) -> list[str]:
    if name == "navsim":
        data = navsim_fixture.write_navsim(tmp_path / "navsim", split="mini")
        return [
            f"data.source.root={data['root']}",
            f"data.source.maps_root={data['maps']}",
            "data.source.split_logs={train: mini}",
            "data.splits={train: train, val: train, test: train}",
            "model.net.num_views=8",
        ]
    if name == "nuscenes":
        nuscenes_fixture.write_nuscenes(tmp_path / "nusc")
        return [
            f"data.source.root={tmp_path / 'nusc'}",
            f"data.source.version={nuscenes_fixture.VERSION}",
            "data.splits={train: tiny_train, val: tiny_val, test: tiny_val}",
            "data.n_hist=1",
            "data.n_future=1",
        ]
    b2d_fixture.write_clip(tmp_path / "b2d")
    split = tmp_path / "b2d" / "splits.json"
    split.write_text(json.dumps({"train": [f"v1/{b2d_fixture.CLIP}"], "val": [f"v1/{b2d_fixture.CLIP}"]}))
    return [
        f"data.source.root={tmp_path / 'b2d'}",
        f"data.source.split_file={split}",
        "data.splits={train: train, val: train, test: train}",
        "data.n_hist=1",
        "data.n_future=4",
    ]


def real_cfg(world, tmp_path: Path, extra: list[str]):
    """The tiny overrides minus those of the synthetic generator (real datasets have no ``data.prepare``)."""
    base = [o for o in tiny_overrides(world, tmp_path) if not o.startswith(("data.prepare.", "anchors."))]
    return compose_cfg("train", base + extra, tmp_path / "run")


@pytest.mark.parametrize(
    "experiment,dataset",
    [
        ("synthetic", None),
        ("navsim_v1", "navsim"),
        ("navsim_v2", "navsim"),
        ("bench2drive", "b2d"),
        ("nuscenes", "nuscenes"),
    ],
)
def test_experiment_fast_dev_run(make_cfg, tiny_world, tmp_path, experiment, dataset):
    """Every experiment's wiring (data source, system flavour, metrics) at the CPU model size."""
    extra = [
        f"+experiment={experiment}",
        "model/net=cpu",
        "backbone=resnet18",
        "backbone.pretrained=false",
        "trainer=cpu",
        "debug=fdr",
        "data.image_hw=[32,64]",
        "data.batch_size=2",
        "data.num_workers=0",
    ]
    a = tiny_world["anchors"]
    extra += [f"anchors.files.agent={a}/agent.npy", f"anchors.files.map={a}/map.npy"]
    if experiment == "bench2drive":
        extra += [f"anchors.files.path={a}/path.npy", f"anchors.files.traj={a}/traj.npy"]
    else:
        extra += [f"anchors.files.plan={a}/plan.npy"]
    if dataset:
        extra += _real(tmp_path, dataset)
    else:
        extra += ["data.prepare.rig=nuscenes6", "data.prepare.scenes=4", "model.net.num_views=6"]
    cfg = make_cfg("train", extra) if not dataset else real_cfg(tiny_world, tmp_path, extra)
    metrics = train(cfg)
    assert math.isfinite(metrics["train/loss_step"])
    assert any(k.startswith("val/") for k in metrics), metrics


def test_missing_dataset_names_path_and_docs(tiny_world, tmp_path):
    cfg = real_cfg(tiny_world, tmp_path, ["+experiment=navsim_v1", f"data.source.root={tmp_path / 'nowhere'}"])
    with pytest.raises(DatasetUnavailableError, match=r"(?s)nowhere.*data/README.md"):
        train(cfg)
