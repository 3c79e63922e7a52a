"""The NAVSIM leaderboard pickle unpickles into navsim's own classes: written without navsim, read with faithful
stand-ins registered under navsim's / nuPlan's module paths; without them reading fails naming navsim."""

from __future__ import annotations

import pickle
from dataclasses import fields
from types import SimpleNamespace

import numpy as np
import pytest
from omegaconf import OmegaConf

from tests.agents import navsim_standins as nv
from united.data.navsim import write_navsim_submission
from united.eval import write_submission

pytestmark = pytest.mark.usefixtures("one_thread")

METADATA = {"team_name", "authors", "email", "institution", "country / region"}
TRAJ = np.arange(24, dtype=np.float64).reshape(8, 3) / 10


def read(path):
    with open(path, "rb") as fh:
        return pickle.load(fh)


def check_trajectory(traj, poses):
    assert type(traj) is nv.Trajectory and type(traj.trajectory_sampling) is nv.TrajectorySampling
    assert set(vars(traj)) == {f.name for f in fields(nv.Trajectory)}  # navsim's fields, nothing else
    assert set(vars(traj.trajectory_sampling)) == {f.name for f in fields(nv.TrajectorySampling)}
    assert traj.trajectory_sampling == nv.TrajectorySampling(num_poses=8, time_horizon=4.0, interval_length=0.5)
    assert traj.poses.dtype == np.float32
    np.testing.assert_allclose(traj.poses, poses, rtol=1e-6)


def test_written_without_navsim_reads_as_navsims_classes(tmp_path, monkeypatch):
    write_navsim_submission(tmp_path / "sub.pkl", {"tok": TRAJ, "tok2": TRAJ * 2}, team_name="t", authors=["a"])
    with pytest.raises(ModuleNotFoundError, match="navsim"):  # never silently plain dicts
        read(tmp_path / "sub.pkl")
    nv.install(monkeypatch)
    sub = read(tmp_path / "sub.pkl")
    assert set(sub) == METADATA | {"predictions"} and sub["team_name"] == "t" and sub["authors"] == ["a"]
    (predictions,) = sub["predictions"]  # run_pdm_score_from_submission reads pickle.load(f)["predictions"]
    assert set(predictions) == {"tok", "tok2"}
    check_trajectory(predictions["tok"], TRAJ)
    check_trajectory(predictions["tok2"], TRAJ * 2)


def test_written_with_navsim_installed(tmp_path, monkeypatch):
    nv.install(monkeypatch)
    write_navsim_submission(tmp_path / "sub.pkl", {"tok": TRAJ})
    check_trajectory(read(tmp_path / "sub.pkl")["predictions"][0]["tok"], TRAJ)


def test_v2_two_stage_layout(tmp_path, monkeypatch):
    write_navsim_submission(tmp_path / "v2.pkl", {"a": TRAJ}, version="v2", second_stage={"b": -TRAJ})
    nv.install(monkeypatch)
    sub = read(tmp_path / "v2.pkl")
    assert set(sub) == METADATA | {"first_stage_predictions", "second_stage_predictions"}
    check_trajectory(sub["first_stage_predictions"][0]["a"], TRAJ)
    check_trajectory(sub["second_stage_predictions"][0]["b"], -TRAJ)


def test_bad_submissions_are_refused(tmp_path):
    with pytest.raises(ValueError, match="tok"):
        write_navsim_submission(tmp_path / "bad.pkl", {"tok": TRAJ[:6]})
    with pytest.raises(ValueError, match="tok"):
        write_navsim_submission(tmp_path / "bad.pkl", {"tok": TRAJ * np.nan})
    with pytest.raises(ValueError, match="second_stage"):
        write_navsim_submission(tmp_path / "bad.pkl", {"tok": TRAJ}, version="v2")
    with pytest.raises(ValueError, match="version"):
        write_navsim_submission(tmp_path / "bad.pkl", {"tok": TRAJ}, version="v3")


def test_eval_writes_the_systems_plans(tmp_path, monkeypatch):
    system = SimpleNamespace(submission={"tok": TRAJ.tolist()})
    cfg = OmegaConf.create({"paths": {"output_dir": str(tmp_path)}, "model": {"pdm_version": "v1"}})
    path = write_submission(system, cfg)
    nv.install(monkeypatch)
    check_trajectory(read(path)["predictions"][0]["tok"], TRAJ)
