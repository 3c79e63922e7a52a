"""Fuzz table of bad inputs: corruptions of a tiny synthetic world, of each real-format fixture (NAVSIM,
Bench2Drive, nuScenes) and of anchor files. Each must end in an error that names the file (and the field where
there is one) or, under ``skip_bad_frames=True``, in a counted skip, and must leave nothing half-written behind."""

from __future__ import annotations

import gzip
import json
import pickle
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.fixtures import b2d_fixture, navsim_fixture, nuscenes_fixture
from united.data.schema import SchemaError
from united.data.synthetic import SyntheticSource, storage
from united.data.synthetic.__main__ import main as generate
from united.model.matching import hungarian
from united.model.priors import AnchorError, load_anchor
from united.utils.checks import NonFiniteLossError

TINY = ["--scenes", "3", "--frames", "4", "--image-size", "16", "32"]
SCENE = "scenes/scene_00000"


@dataclass(frozen=True)
class Named:
    """The walk raises ``error`` whose message matches ``pattern`` (the file name, then the field)."""

    error: type[Exception]
    pattern: str


@dataclass(frozen=True)
class Skipped:
    """With ``skip_bad_frames=True`` the walk succeeds and the source counts ``count`` skips; without, ``named``."""

    count: int
    named: Named


# ---------------------------------------------------------------- corruptions
def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def garble(path: Path) -> None:
    """Random bytes over the middle half (same length: only a content check can notice)."""
    data = bytearray(path.read_bytes())
    n = len(data)
    data[n // 4 : 3 * n // 4] = np.random.default_rng(0).integers(0, 256, 3 * n // 4 - n // 4, np.uint8).tobytes()
    path.write_bytes(bytes(data))


def delete(path: Path) -> None:
    path.unlink()


def empty(path: Path) -> None:
    path.write_bytes(b"")


def edit_json(fn: Callable[[dict], object]) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        doc = json.loads(path.read_text())
        path.write_text(json.dumps(fn(doc) or doc))

    return apply


def drop_key(key: str) -> Callable[[Path], None]:
    return edit_json(lambda d: d.pop(key) and None)


def npz_without(member: str) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files if k != member}
        storage._write_npz(path, arrays)

    return apply


def npz_with(member: str, value: Callable[[np.ndarray], np.ndarray]) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        arrays[member] = value(arrays[member])
        storage._write_npz(path, arrays)

    return apply


def gz_json(fn: Callable[[dict], object]) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        with gzip.open(path, "rt") as f:
            doc = json.load(f)
        with gzip.open(path, "wt") as f:
            json.dump(fn(doc) or doc, f)

    return apply


def other_size_jpeg(path: Path) -> None:
    import cv2

    cv2.imwrite(str(path), np.zeros((8, 8, 3), np.uint8))


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def check(walk: Callable[[bool], int], expected: Named | Skipped) -> None:
    named = expected.named if isinstance(expected, Skipped) else expected
    with pytest.raises(named.error, match=named.pattern):
        walk(False)
    if isinstance(expected, Skipped):
        assert walk(True) == expected.count


# ---------------------------------------------------------------- synthetic world
@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fuzz") / "world"
    generate(["--out", str(root), *TINY])
    return root


def walker(make_source: Callable, splits: Callable) -> Callable[[bool], int]:
    """``walk(skip)``: build the source, load every frame of ``splits(source)`` with its images, return the skips."""

    def walk(skip: bool) -> int:
        source = make_source(skip)
        for scene in sorted({s for split in splits(source) for s in source.scenes(split)}):
            for i in range(source.num_frames(scene)):
                source.load_frame(scene, i)
        return source.skipped

    return walk


def synthetic_walk(root: Path) -> Callable[[bool], int]:
    return walker(lambda skip: SyntheticSource(root, skip_bad_frames=skip), lambda source: list(source.splits))


SYNTHETIC = {
    "meta.json truncated": ("meta.json", truncate, Named(SchemaError, r"meta\.json: not valid JSON")),
    "meta.json garbled": ("meta.json", garble, Named(SchemaError, r"meta\.json")),
    "meta.json deleted": ("meta.json", delete, Named(FileNotFoundError, r"meta\.json")),
    "meta.json not an object": ("meta.json", edit_json(lambda d: [d]), Named(SchemaError, r"meta\.json.*object")),
    "meta.json without rig": ("meta.json", drop_key("rig"), Named(SchemaError, r"meta\.json: missing field 'rig'")),
    "splits.json truncated": ("splits.json", truncate, Named(SchemaError, r"splits\.json: not valid JSON")),
    "splits.json garbled": ("splits.json", garble, Named(SchemaError, r"splits\.json")),
    "splits.json deleted": ("splits.json", delete, Named(FileNotFoundError, r"splits\.json")),
    "splits.json split not a list": (
        "splits.json",
        edit_json(lambda d: {**d, "train": 3}),
        Named(SchemaError, r"splits\.json: field 'train'"),
    ),
    "scene.json truncated": (f"{SCENE}/scene.json", truncate, Named(SchemaError, r"scene\.json: not valid JSON")),
    "scene.json garbled": (f"{SCENE}/scene.json", garble, Named(SchemaError, r"scene\.json")),
    "scene.json deleted": (f"{SCENE}/scene.json", delete, Named(FileNotFoundError, r"scene_00000/scene\.json")),
    "scene.json without images": (
        f"{SCENE}/scene.json",
        drop_key("images"),
        Named(SchemaError, r"scene\.json: missing field 'images'"),
    ),
    "scene.json frame missing a camera": (
        f"{SCENE}/scene.json",
        edit_json(lambda d: d["images"][1].pop() and None),
        Named(SchemaError, r"scene\.json: field 'images\[1\]'"),
    ),
    "scene.json image_size not [H, W]": (
        f"{SCENE}/scene.json",
        edit_json(lambda d: {**d, "image_size": [16]}),
        Named(SchemaError, r"scene\.json: field 'image_size'"),
    ),
    "scene.npz truncated": (f"{SCENE}/scene.npz", truncate, Named(SchemaError, r"scene\.npz")),
    "scene.npz garbled": (f"{SCENE}/scene.npz", garble, Named(SchemaError, r"scene\.npz")),
    "scene.npz empty": (f"{SCENE}/scene.npz", empty, Named(FileNotFoundError, r"scene\.npz is missing or empty")),
    "scene.npz without a box array": (
        f"{SCENE}/scene.npz",
        npz_without("002/boxes"),
        Named(SchemaError, r"scene\.npz: missing array '002/boxes'"),
    ),
    "scene.npz without an ego future": (
        f"{SCENE}/scene.npz",
        npz_without("000/ego_poses"),
        Named(SchemaError, r"scene\.npz: missing array '000/ego_poses'"),
    ),
    "scene.npz without intrinsics": (
        f"{SCENE}/scene.npz",
        npz_without("intrinsics"),
        Named(SchemaError, r"scene\.npz: missing array 'intrinsics'"),
    ),
    "scene.npz NaN box": (
        f"{SCENE}/scene.npz",
        npz_with("001/boxes", lambda a: a * np.nan),
        Named(SchemaError, r"scene\.npz.*agents\.boxes"),
    ),
    "image undecodable": (f"{SCENE}/images/001_CAM_FRONT.jpg", garble, Named(SchemaError, r"001_CAM_FRONT\.jpg")),
    "image of another size": (
        f"{SCENE}/images/001_CAM_BACK.jpg",
        other_size_jpeg,
        Named(SchemaError, r"001_CAM_BACK\.jpg has size"),
    ),
    "image deleted": (
        f"{SCENE}/images/002_CAM_FRONT.jpg",
        delete,
        Skipped(1, Named(FileNotFoundError, r"002_CAM_FRONT\.jpg is missing")),
    ),
    "image empty": (
        f"{SCENE}/images/003_CAM_BACK_LEFT.jpg",
        empty,
        Skipped(1, Named(FileNotFoundError, r"003_CAM_BACK_LEFT\.jpg is missing or empty")),
    ),
}


@pytest.mark.parametrize("case", SYNTHETIC)
def test_synthetic_world_corruption(world, tmp_path, case):
    relpath, corrupt, expected = SYNTHETIC[case]
    root = tmp_path / "world"
    shutil.copytree(world, root)
    corrupt(root / relpath)
    before = files(root)
    check(synthetic_walk(root), expected)
    assert files(root) == before  # reading never writes


def test_synthetic_root_that_is_a_file(tmp_path):
    (tmp_path / "root").write_text("x")
    with pytest.raises(NotADirectoryError, match=r"root.*is a file"):
        SyntheticSource(tmp_path / "root")


def test_generator_failures_leave_no_partial_output(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    (tmp_path / "file").write_text("x")
    for target in (tmp_path / "file", tmp_path / "file" / "below"):  # --out, or a parent of it, is a file
        with pytest.raises(SystemExit):
            generate(["--out", str(target), *TINY])
        assert "is a file, not a directory" in capsys.readouterr().err
    real = storage.write_scene

    def fail_on_second(root, index, settings):
        if index == 1:
            raise KeyboardInterrupt  # an interrupt (or any error) while the world is half written
        return real(root, index, settings)

    monkeypatch.setattr(storage, "write_scene", fail_on_second)
    with pytest.raises(KeyboardInterrupt):
        generate(["--out", str(out), *TINY])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # no world, no temporary directory
    monkeypatch.setattr(storage, "write_scene", real)
    generate(["--out", str(out), *TINY])
    world = files(out)
    monkeypatch.setattr(storage, "write_scene", fail_on_second)
    with pytest.raises(KeyboardInterrupt):
        generate(["--out", str(out), "--seed", "1", "--overwrite", *TINY])
    assert files(out) == world and sorted(p.name for p in tmp_path.iterdir()) == ["file", "out"]


# ---------------------------------------------------------------- real-format fixtures
def navsim_walk(root: Path) -> Callable[[bool], int]:
    from united.data.navsim import NavsimSource

    return walker(
        lambda skip: NavsimSource(str(root), split_logs={"train": "mini"}, skip_bad_frames=skip),
        lambda source: ["train"],
    )


def b2d_walk(root: Path) -> Callable[[bool], int]:
    from united.data.bench2drive import Bench2DriveSource

    return walker(lambda skip: Bench2DriveSource(str(root), skip_bad_frames=skip), lambda source: ["all"])


def nuscenes_walk(root: Path) -> Callable[[bool], int]:
    from united.data.nuscenes import NuScenesSource

    return walker(
        lambda skip: NuScenesSource(str(root), version=nuscenes_fixture.VERSION, skip_bad_frames=skip),
        lambda source: ["tiny_train", "tiny_val"],
    )


def edit_pickle(fn: Callable[[list], None]) -> Callable[[Path], None]:
    def apply(path: Path) -> None:
        frames = pickle.loads(path.read_bytes())
        fn(frames)
        path.write_bytes(pickle.dumps(frames))

    return apply


NAV_LOG = f"navsim_logs/mini/{navsim_fixture.LOG}.pkl"
NAV_CAM = f"sensor_blobs/mini/{navsim_fixture.LOG}/CAM_F0"
B2D = f"v1/{b2d_fixture.CLIP}"
NUSC = nuscenes_fixture.VERSION
REAL = {
    "navsim log truncated": ("navsim", NAV_LOG, truncate, Named(SchemaError, r"\.pkl.*cannot read pickle")),
    "navsim log garbled": ("navsim", NAV_LOG, garble, Named(SchemaError, r"\.pkl")),
    "navsim frame without its ego pose": (
        "navsim",
        NAV_LOG,
        edit_pickle(lambda fr: fr[4].pop("ego2global_rotation")),
        Named(SchemaError, r"\.pkl frame 4.*'ego2global_rotation'"),
    ),
    "navsim NaN ego translation": (
        "navsim",
        NAV_LOG,
        edit_pickle(lambda fr: fr[5]["ego2global_translation"].fill(np.nan)),
        Named(SchemaError, r"\.pkl: field '.+' contains NaN or inf"),
    ),
    "navsim camera image deleted": (
        "navsim",
        f"{NAV_CAM}/{6:016x}.jpg",
        delete,
        Skipped(1, Named(SchemaError, f"{6:016x}" r"\.jpg")),
    ),
    "b2d anno truncated": ("b2d", f"{B2D}/anno/00010.json.gz", truncate, Named(SchemaError, r"00010\.json\.gz")),
    "b2d anno garbled": ("b2d", f"{B2D}/anno/00010.json.gz", garble, Named(SchemaError, r"00010\.json\.gz")),
    "b2d anno without bounding_boxes": (
        "b2d",
        f"{B2D}/anno/00010.json.gz",
        gz_json(lambda d: d.pop("bounding_boxes") and None),
        Named(SchemaError, r"00010\.json\.gz.*bounding_boxes"),
    ),
    # Bench2Drive and nuScenes check their camera files when a frame is loaded, not when it is indexed: no skip
    "b2d camera image deleted": (
        "b2d",
        f"{B2D}/camera/rgb_front/00010.jpg",
        delete,
        Named(SchemaError, r"rgb_front/00010\.jpg"),
    ),
    "nuscenes camera image deleted": (
        "nuscenes",
        "samples/CAM_FRONT",
        lambda p: delete(sorted(p.iterdir())[0]),
        Named(SchemaError, r"CAM_FRONT/sample_0_0\.jpg.*'sample_data\[CAM_FRONT\]"),
    ),
    "nuscenes table truncated": ("nuscenes", f"{NUSC}/sample.json", truncate, Named(SchemaError, r"sample\.json")),
    "nuscenes splits.json garbled": ("nuscenes", f"{NUSC}/splits.json", garble, Named(SchemaError, r"splits\.json")),
}
WRITERS = {
    "navsim": (lambda r: navsim_fixture.write_navsim(r, with_map=False), navsim_walk),
    "b2d": (b2d_fixture.write_clip, b2d_walk),
    "nuscenes": (lambda r: nuscenes_fixture.write_nuscenes(r, with_map=False), nuscenes_walk),
}


@pytest.fixture(scope="module")
def real_roots(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("real")
    for name, (write, _) in WRITERS.items():
        write(base / name)
    return {name: base / name for name in WRITERS}


@pytest.mark.parametrize("case", REAL)
def test_real_format_corruption(real_roots, tmp_path, case):
    fmt, relpath, corrupt, expected = REAL[case]
    root = tmp_path / fmt
    shutil.copytree(real_roots[fmt], root)
    corrupt(root / relpath)
    before = files(root)
    check(WRITERS[fmt][1](root), expected)
    assert files(root) == before


# ---------------------------------------------------------------- anchor files
def npy(a) -> Callable[[Path], None]:
    return lambda path: np.save(path, a)


ANCHORS = {
    "no rows": ("plan_0.npy", npy(np.zeros((0, 8, 2), np.float32)), r"plan_0\.npy.*shape \(0, 8, 2\) holds no anchors"),
    "NaN": ("plan_4.npy", npy(np.full((4, 8, 2), np.nan, np.float32)), r"plan_4\.npy.*4 of 4 anchors hold NaN"),
    "inf in one anchor": (
        "agent_3.npy",
        npy(np.r_[np.zeros((2, 11)), np.full((1, 11), np.inf)]),
        r"agent_3\.npy.*1 of 3 anchors hold NaN or inf \(first: anchor 2\)",
    ),
    "one-dimensional": ("map.npy", npy(np.zeros(40, np.float32)), r"map\.npy.*shape \(40,\)"),
    "strings": ("map.npy", npy(np.array(["a", "b"])), r"map\.npy.*numeric"),
    "object array (pickle)": ("plan.npy", npy(np.array([{"a": 1}], dtype=object)), r"plan\.npy.*not a readable"),
    "truncated": ("plan.npy", lambda p: (np.save(p, np.zeros((4, 8, 2))), truncate(p)), r"plan\.npy.*not a readable"),
    "random bytes": ("plan.npy", lambda p: p.write_bytes(bytes(range(256)) * 4), r"plan\.npy.*not a readable"),
    "an npz archive": (
        "plan.npy",
        lambda p: np.savez(p.with_suffix(""), plan=np.zeros((4, 8, 2))) or p.with_suffix(".npz").rename(p),
        r"plan\.npy.*npz archive",
    ),
    "count in the name disagrees": (
        "plan_8.npy",
        npy(np.zeros((4, 8, 2), np.float32)),
        r"plan_8\.npy.*holds 4 anchors, its name says 8.*anchors\.counts\.plan=8",
    ),
}


@pytest.mark.parametrize("case", ANCHORS)
def test_anchor_file_corruption(tmp_path, case):
    name, write, pattern = ANCHORS[case]
    write(tmp_path / name)
    with pytest.raises(AnchorError, match=pattern):
        load_anchor("plan", tmp_path / name)


def test_anchor_count_without_its_file_names_the_option_and_the_counts_there(tmp_path):
    np.save(tmp_path / "plan_16.npy", np.zeros((16, 8, 2), np.float32))
    with pytest.raises(
        FileNotFoundError,
        match=r"anchors\.counts\.plan=8: no anchor file .*plan_8\.npy.*has "
        r"plan_16\.npy.*anchors\.counts\.plan=8",
    ):
        load_anchor("plan", tmp_path / "plan_8.npy")
    assert load_anchor("plan", tmp_path / "plan_16.npy").shape == (16, 8, 2)


# ---------------------------------------------------------------- predictions of a diverged run
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_diverged_predictions_stop_before_the_matcher_naming_the_task(bad):
    cost = torch.rand(5, 3)
    cost[2, 1] = bad
    with pytest.raises(NonFiniteLossError, match=r"task 'map': 1 of 15 Hungarian matching costs are NaN or inf"):
        hungarian(cost, "map")
    rows, cols = hungarian(torch.tensor([[1.0, 0.0], [0.0, 1.0], [5.0, 5.0]]), "agent")
    assert rows.tolist() == [0, 1] and cols.tolist() == [1, 0]
