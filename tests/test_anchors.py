"""K-means anchors: recovery of known clusters, the written files and report, the Hydra CLI."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra.errors import InstantiationException
from omegaconf import OmegaConf

from tests.fixtures import navsim_fixture as nav
from united.anchors import build_anchors, coverage, kmeans
from united.data.schema import Agents, Cameras, EgoFuture, EgoState, Frame, MapData
from united.model.priors import AnchorError

CENTRES = np.array([[10.0, 0.0, 0.5], [-20.0, 8.0, 1.0], [30.0, -15.0, 0.0]])


def frame(i: int, rng) -> Frame:
    """A frame with one box near each of CENTRES (size 2 x 4 x 1.5) and a straight 8 m/s future."""
    n = len(CENTRES)
    boxes = np.zeros((n, 7), np.float32)
    boxes[:, :3] = CENTRES + rng.normal(0, 0.1, (n, 3))
    boxes[:, 3:6] = [4.0, 2.0, 1.5]
    agents = Agents(
        boxes,
        np.zeros((n, 2), np.float32),
        np.zeros(n, np.int64),
        np.arange(n),
        np.zeros((n, 12, 2)),
        np.zeros((n, 12), bool),
    )
    speed = 8.0 if i % 2 else 2.0  # two trajectory modes
    poses = np.zeros((8, 3), np.float32)
    poses[:, 0] = speed * 0.5 * np.arange(1, 9)
    path = np.stack([np.arange(1, 21), np.zeros(20)], 1).astype(np.float32)
    lines = [np.array([[-10.0, 3.0 * (i % 2)], [10.0, 3.0 * (i % 2)]])]
    cams = Cameras(("C",), np.eye(3)[None].astype(np.float32), np.eye(4)[None].astype(np.float32), (4, 4))
    return Frame(
        f"t{i}",
        "s",
        i,
        0.5 * i,
        cams,
        EgoState(np.eye(4), np.zeros(2), np.zeros(2)),
        agents,
        MapData(lines=lines, line_labels=np.zeros(1, np.int64)),
        EgoFuture(poses, np.ones(8, bool), path, np.ones(20, bool), np.full(6, speed), np.ones(6, bool)),
    )


class ClusteredSource:
    name = "clustered"

    def __init__(self, n: int = 40):
        rng = np.random.default_rng(0)
        self.frames = [frame(i, rng) for i in range(n)]

    def scenes(self, split):
        return ["s"]

    def num_frames(self, scene):
        return len(self.frames)

    def load_frame(self, scene, index, with_images=True):
        return self.frames[index]


def test_kmeans_recovers_centres():
    rng = np.random.default_rng(1)
    pts = np.concatenate([c + rng.normal(0, 0.2, (50, 3)) for c in CENTRES])
    found = kmeans(pts, 3, seed=0)
    order = np.argsort(found[:, 0])
    np.testing.assert_allclose(found[order], CENTRES[np.argsort(CENTRES[:, 0])], atol=0.1)
    np.testing.assert_array_equal(kmeans(pts, 3, seed=0), found)  # deterministic for a seed


def test_coverage_is_mean_nearest_distance():
    gt = np.array([[0.0, 0.0], [3.0, 4.0], [10.0, 0.0]])
    assert coverage(gt, np.array([[0.0, 0.0], [10.0, 1.0]])) == pytest.approx((0 + 5 + 1) / 3)


def test_build_anchors_files_encoding_and_report(tmp_path):
    counts = {"agent": 3, "map": 2, "plan": 2, "path": 1, "traj": 2}
    out = build_anchors(ClusteredSource(), "train", counts, tmp_path)
    agent = np.load(tmp_path / "agent.npy")
    assert agent.shape == (3, 11)
    np.testing.assert_allclose(agent[np.argsort(agent[:, 0]), :3], CENTRES[np.argsort(CENTRES[:, 0])], atol=0.1)
    np.testing.assert_allclose(agent[:, 3:6], np.log([[2.0, 4.0, 1.5]] * 3), atol=1e-5)  # log w, l, h
    np.testing.assert_allclose(agent[:, 6:], [[0, 1, 0, 0, 0]] * 3)
    plan = np.load(tmp_path / "plan.npy")
    assert plan.shape == (2, 8, 2)
    np.testing.assert_allclose(sorted(plan[:, -1, 0]), [8.0, 32.0], atol=1e-4)  # the two speed modes
    assert np.load(tmp_path / "map.npy").shape == (2, 20, 2) and np.load(tmp_path / "path.npy").shape == (1, 20, 2)
    assert np.load(tmp_path / "traj.npy").shape == (2, 6, 2)
    report = json.loads((tmp_path / "anchors_report.json").read_text())
    assert report["plan"]["num_gt"] == 40 and report["plan"]["coverage_m"] == pytest.approx(0.0, abs=1e-4)
    assert report["path"]["coverage_m"] == pytest.approx(0.0, abs=1e-4)
    assert 0.0 < report["agent"]["coverage_m"] < 0.3
    assert set(out) == set(counts)


def test_too_few_ground_truth_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"counts\.plan = 50 .* only 40"):
        build_anchors(ClusteredSource(), "train", {"plan": 50}, tmp_path)
    with pytest.raises(ValueError, match=r"counts\.plan = 3 .* \(2 distinct\)"):  # k-means++ would give NaN
        build_anchors(ClusteredSource(), "train", {"plan": 3}, tmp_path)
    with pytest.raises(ValueError, match="unknown tasks"):
        build_anchors(ClusteredSource(), "train", {"plans": 1}, tmp_path)


def test_cli_with_a_hydra_config(tmp_path):
    data = nav.write_navsim(tmp_path / "navsim", with_map=False)
    conf = tmp_path / "conf"
    (conf / "data").mkdir(parents=True)
    (conf / "data" / "navsim_fixture.yaml").write_text(
        f"source:\n  _target_: united.data.navsim.NavsimSource\n  root: {data['root']}\n  split_logs: {{train: mini}}\n"
    )
    (conf / "anchors.yaml").write_text(
        "defaults:\n  - data: navsim_fixture\n  - _self_\n"
        f"out_dir: {tmp_path / 'out'}\ncounts: {{agent: 2, map: 0, plan: 2, path: 0, traj: 1}}\n"
        "file_name: '{kind}_{count}.npy'\n"
    )
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "united.anchors",
            f"--config-path={conf}",
            "--config-name=anchors",
            "hydra.run.dir=" + str(tmp_path / "hydra"),
        ],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert np.load(tmp_path / "out" / "plan_2.npy").shape == (2, 8, 2)
    assert np.load(tmp_path / "out" / "agent_2.npy").shape == (2, 11)
    assert "plan: 2 anchors" in res.stdout


def test_anchors_of_several_counts_are_cached_side_by_side(tmp_path):
    for plan in (1, 2):
        build_anchors(ClusteredSource(), "train", {"plan": plan}, tmp_path, file_name="{kind}_{count}.npy")
    assert [len(np.load(tmp_path / f"plan_{k}.npy")) for k in (1, 2)] == [1, 2]
    report = json.loads((tmp_path / "anchors_report.json").read_text())
    assert report["plan_1"]["count"] == 1 and report["plan_2"]["count"] == 2


def _network(data_dir: Path, overrides: list[str]):
    """The train config's network built on anchors under ``data_dir``/anchors/synthetic (the shipped layout)."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    with initialize_config_dir(version_base="1.3", config_dir=str(Path(__file__).resolve().parents[1] / "conf")):
        cfg = compose("train", overrides=[f"paths.data_dir={data_dir}", *overrides])
    return instantiate(cfg.model.net)


def test_an_anchor_count_override_is_used_or_refused_never_ignored(tmp_path):
    counts = {"agent": 3, "map": 2, "plan": 2, "path": 1, "traj": 2}
    build_anchors(
        ClusteredSource(), "train", counts, tmp_path / "anchors" / "synthetic", file_name="{kind}_{count}.npy"
    )
    override = [f"anchors.counts.{k}={v}" for k, v in counts.items()]
    net = _network(tmp_path, override)
    assert (net.num_anchors("agent"), net.num_anchors("map"), net.num_anchors("plan")) == (3, 2, 2)
    with pytest.raises(InstantiationException, match=r"anchors\.counts\.plan=5: .*plan_5\.npy.*has plan_2\.npy") as err:
        _network(tmp_path, [*override, "anchors.counts.plan=5"])
    assert isinstance(err.value.__cause__, FileNotFoundError)
    np.save(tmp_path / "anchors" / "synthetic" / "map_2.npy", np.full((2, 20, 2), np.nan, np.float32))
    with pytest.raises(InstantiationException, match=r"map_2\.npy \(task 'map'\): 2 of 2 anchors hold NaN") as err:
        _network(tmp_path, override)  # checked before the network is built
    assert isinstance(err.value.__cause__, AnchorError)


def test_the_shipped_anchors_match_their_configured_counts():
    root = Path(__file__).resolve().parents[1] / "data"
    for preset in ("synthetic", "synthetic_paper"):
        net = _network(root, [f"anchors={preset}"])
        counts = OmegaConf.load(root.parent / "conf" / "anchors" / f"{preset}.yaml").counts
        assert [net.num_anchors(t) for t in ("agent", "map", "plan")] == [counts.agent, counts.map, counts.plan]
