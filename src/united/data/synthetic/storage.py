"""On-disk format (no pickle): ``root/meta.json``, ``root/splits.json`` and per scene
``scenes/<scene>/scene.npz`` (all frame arrays, keys ``<frame>/<field>``), ``scene.json`` and
``images/<frame>_<camera>.jpg``. Written deterministically: same seed -> same bytes."""

from __future__ import annotations

import io
import json
import logging
import multiprocessing
import os
import shutil
import tempfile
import zipfile
import zlib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from united.data.schema import (
    POLYGON_LAYERS,
    Agents,
    Cameras,
    Command,
    EgoFuture,
    EgoState,
    Frame,
    MapData,
    SchemaError,
)
from united.data.synthetic.groundtruth import Ranges, SceneGroundTruth
from united.data.synthetic.render import RenderConfig, SceneRenderer
from united.data.synthetic.rigs import RIGS, rig_cameras
from united.data.synthetic.world import World, WorldConfig, simulate

log = logging.getLogger(__name__)
FORMAT_VERSION = 3  # bumped whenever the generator changes what a (settings, seed) pair produces
CREATE_HINT = "python -m united.data.synthetic --out {root} --scenes 120 --seed 0"  # conf/data/synthetic.yaml
WORLD_ENTRIES = {"meta.json", "splits.json", "scenes"}  # all a generated world holds: --overwrite replaces only these


@dataclass(frozen=True)
class DatasetSettings:
    scenes: int = 48
    seed: int = 0
    rig: str = "nuscenes6"
    frames: int = 20  # 10 s at 2 Hz: 3 history + current + 8 future frames leave 9 fully supervised frames
    image_size: tuple[int, int] = (96, 192)
    render: RenderConfig = RenderConfig()

    def to_json(self) -> dict:
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        return {**d, "version": FORMAT_VERSION}


def scene_name(index: int) -> str:
    return f"scene_{index:05d}"


# ---------------------------------------------------------------- writing
def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """np.savez_compressed with fixed zip timestamps, so that identical arrays give identical bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue(), compresslevel=1)  # fast; level 6 saves little on float arrays


def _ragged(prefix: str, arrays: list[np.ndarray], width: int) -> dict[str, np.ndarray]:
    pts = np.concatenate(arrays).astype(np.float32) if arrays else np.zeros((0, width), np.float32)
    return {f"{prefix}_pts": pts, f"{prefix}_len": np.array([len(a) for a in arrays], np.int64)}


def _unragged(data, prefix: str) -> list[np.ndarray]:
    return np.split(data[f"{prefix}_pts"], np.cumsum(data[f"{prefix}_len"])[:-1]) if len(data[f"{prefix}_len"]) else []


def frame_arrays(f: Frame) -> dict[str, np.ndarray]:
    """Everything of a Frame except the cameras (shared per scene) and the strings (in scene.json)."""
    succ = [(k, s) for k, v in f.map.successors.items() for s in v]
    out = {
        "timestamp": np.float64(f.timestamp),
        "command": np.int64(f.ego.command),
        "ego2global": f.ego.ego2global,
        "velocity": f.ego.velocity,
        "acceleration": f.ego.acceleration,
        "boxes": f.agents.boxes,
        "velocities": f.agents.velocities,
        "labels": f.agents.labels,
        "track_ids": f.agents.track_ids,
        "future": f.agents.future,
        "future_valid": f.agents.future_valid,
        "line_labels": f.map.line_labels,
        "centerline_ids": f.map.centerline_ids,
        "successors": np.array(succ, np.int64).reshape(-1, 2),
        "route": f.map.route,
        "route_lane_ids": f.map.route_lane_ids,
        "centerline_roadblock_ids": f.map.centerline_roadblock_ids,
        "centerline_speed_limits": f.map.centerline_speed_limits,
        "route_roadblock_ids": f.map.route_roadblock_ids,
        **{f"ego_{k}": v for k, v in vars(f.ego_future).items()},
        **_ragged("lines", f.map.lines, 2),
        **_ragged("centerlines", f.map.centerlines, 2),
    }
    for layer in POLYGON_LAYERS:
        out.update(_ragged(f"poly_{layer}", f.map.polygons.get(layer, []), 2))
    out.update({f"poly_{layer}_ids": ids for layer, ids in f.map.polygon_ids.items()})
    return out


def scene_seeds(dataset_seed: int, index: int) -> tuple[int, int]:
    """(world seed, render seed) of scene ``index``: they depend only on (dataset seed, scene index)."""
    return tuple(int(s.generate_state(1)[0]) for s in np.random.SeedSequence([dataset_seed, index]).spawn(2))


def write_scene(root: Path, index: int, settings: DatasetSettings) -> str:
    """Simulate, render and write one scene."""
    name = scene_name(index)
    world_seed, render_seed = scene_seeds(settings.seed, index)
    world = World(world_seed, WorldConfig())
    snaps = simulate(world, settings.frames)
    cameras = rig_cameras(settings.rig, settings.image_size)
    gt = SceneGroundTruth(world, snaps, name, Ranges())
    renderer = SceneRenderer(world.network, cameras, settings.render, seed=render_seed)
    scene_dir = root / "scenes" / name
    (scene_dir / "images").mkdir(parents=True, exist_ok=True)
    arrays = {"intrinsics": cameras.intrinsics, "cam2ego": cameras.cam2ego}
    images = []
    for i, snap in enumerate(snaps):
        frame = gt.frame(i, cameras).validate(source=str(scene_dir))
        arrays.update({f"{i:03d}/{k}": v for k, v in frame_arrays(frame).items()})
        files = [f"images/{i:03d}_{cam}.jpg" for cam in cameras.names]
        for file, img in zip(files, renderer.render(snap)):
            cv2.imwrite(str(scene_dir / file), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        images.append(files)
    _write_npz(scene_dir / "scene.npz", arrays)
    meta = {
        "scene": name,
        "frames": len(snaps),
        "cameras": list(cameras.names),
        "images": images,
        "image_size": list(settings.image_size),
    }
    (scene_dir / "scene.json").write_text(json.dumps(meta, sort_keys=True))
    return name


def _write_scene_star(args: tuple) -> str:
    return write_scene(*args)


def make_splits(n: int, seed: int) -> dict[str, list[str]]:
    """80/10/10 by scene; at least one scene per split once there are 3 (fewer: train first, then val)."""
    order = np.random.default_rng([seed, 7]).permutation(n)
    n_val = max(1, round(0.1 * n)) if n >= 2 else 0
    n_test = max(1, round(0.1 * n)) if n >= 3 else 0
    names = [scene_name(int(i)) for i in order]
    splits = {"val": names[:n_val], "test": names[n_val : n_val + n_test], "train": names[n_val + n_test :]}
    return {k: sorted(v) for k, v in splits.items()}


def settings_diff(found: dict, settings: DatasetSettings) -> dict:
    """{key: (found, requested)} where a stored ``meta.json`` differs from ``settings`` (format version included)."""
    return {k: (found.get(k), v) for k, v in settings.to_json().items() if found.get(k) != v}


def _dataset_dir(root: Path) -> Path:
    """``root`` as a dataset directory: a NotADirectoryError naming it when it (or a parent) is a file."""
    for path in (root, *root.parents):
        if path.exists() and not path.is_dir():
            raise NotADirectoryError(
                f"synthetic dataset directory {root} (--out / data.source.root): {path} is a file, not a directory"
            )
    return root


def _holds_same_world(root: Path, settings: DatasetSettings, overwrite: bool) -> bool:
    """True when ``root`` already holds the world of ``settings``; an error when it holds anything that
    generating would replace, unless ``overwrite`` (which replaces a world, never other files)."""
    if not root.exists() or not any(root.iterdir()):
        return False
    others = sorted(p.name for p in root.iterdir() if p.name not in WORLD_ENTRIES)
    if others:
        raise FileExistsError(
            f"{root} holds files that are not a synthetic world ({', '.join(others[:5])}); "
            "refusing to write there: choose a new or empty directory"
        )
    if overwrite:
        return False
    meta = root / "meta.json"
    if not meta.is_file():
        raise FileExistsError(
            f"{root} holds an incomplete synthetic world (no meta.json); delete it or pass --overwrite to regenerate it"
        )
    diff = settings_diff(_read_json(meta), settings)
    if diff:
        raise FileExistsError(
            f"synthetic world at {root} was made with other settings (found, requested): {diff}; "
            "delete it, choose another directory, or pass --overwrite to replace it"
        )
    return True


def generate_dataset(
    root: str | os.PathLike, settings: DatasetSettings, workers: int = 1, overwrite: bool = False
) -> Path:
    """Write a whole dataset at ``root`` (absent or empty). A world of the same settings already there is kept as
    it is (generation is deterministic: it would write the same bytes); a different one is refused unless
    ``overwrite``. The world is written into a temporary directory beside ``root`` and renamed into place when
    complete, so a failure or an interrupt leaves ``root`` as it was."""
    root = _dataset_dir(Path(root))
    if settings.rig not in RIGS:
        raise ValueError(f"unknown camera rig '{settings.rig}'; available: {sorted(RIGS)}")
    if _holds_same_world(root, settings, overwrite):
        log.info("synthetic world at %s already has these settings: kept", root)
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent))
    try:
        _write_world(tmp, settings, workers, label=root)
        if root.exists():  # empty, or a world to replace: moved aside first, so a world is always whole
            old = tmp.with_name(tmp.name + ".old")
            root.rename(old)
            tmp.rename(root)
            shutil.rmtree(old)
        else:
            tmp.rename(root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return root


def _write_world(root: Path, settings: DatasetSettings, workers: int, label: Path) -> None:
    """Every scene, then ``splits.json`` and ``meta.json`` (last: its presence marks a complete world)."""
    jobs = [(root, i, settings) for i in range(settings.scenes)]
    with tqdm(total=len(jobs), desc=f"synthetic scenes -> {label}", unit="scene") as bar:
        if workers > 1:
            with multiprocessing.get_context("spawn").Pool(workers) as pool:
                for _ in pool.imap_unordered(_write_scene_star, jobs):
                    bar.update()
        else:
            for job in jobs:
                _write_scene_star(job)
                bar.update()
    (root / "splits.json").write_text(json.dumps(make_splits(settings.scenes, settings.seed), sort_keys=True, indent=1))
    (root / "meta.json").write_text(json.dumps(settings.to_json(), sort_keys=True, indent=1))


def ensure_synthetic(
    root: str | os.PathLike,
    scenes: int = 48,
    seed: int = 0,
    rig: str = "nuscenes6",
    frames: int = 20,
    image_size: tuple[int, int] = (96, 192),
    workers: int = 1,
) -> Path:
    """Generate the dataset at ``root`` unless it is there (``generate_dataset``: kept when its settings are these,
    refused when they differ), as the data module's ``prepare_data`` does on first use."""
    return generate_dataset(root, DatasetSettings(scenes, seed, rig, frames, tuple(image_size)), workers)


# ---------------------------------------------------------------- reading
def _read_json(path: Path) -> dict:
    """A JSON object file of the dataset; a SchemaError naming it when it is truncated, corrupt or not an object."""
    try:
        value = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SchemaError(
            f"{path}: not valid JSON ({err}); the file is truncated or corrupt, regenerate the dataset"
        ) from err
    if not isinstance(value, dict):
        raise SchemaError(f"{path}: expected a JSON object, found {type(value).__name__}")
    return value


def _field(doc: dict, key: str, path: Path, kind: type):
    """``doc[key]`` of the JSON file ``path``, a SchemaError naming file and field when absent or mistyped."""
    if key not in doc:
        raise SchemaError(f"{path}: missing field '{key}'")
    if not isinstance(doc[key], kind):
        raise SchemaError(f"{path}: field '{key}' is a {type(doc[key]).__name__}, not a {kind.__name__}")
    return doc[key]


def _string_list(value, field: str, path: Path, length: int | None = None) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value) or length not in (None, len(value)):
        raise SchemaError(
            f"{path}: field '{field}' must be a list of {length or 'any number of'} strings, got {str(value)[:80]}"
        )
    return value


def _read_scene_meta(path: Path) -> dict:
    """scene.json: cameras, image_size (H, W) and per stored frame one image file per camera."""
    meta = _read_json(path)
    cameras = _string_list(_field(meta, "cameras", path, list), "cameras", path)
    size = _field(meta, "image_size", path, list)
    if len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size):
        raise SchemaError(f"{path}: field 'image_size' must be [H, W] of positive integers, got {size}")
    for i, files in enumerate(_field(meta, "images", path, list)):
        _string_list(files, f"images[{i}]", path, len(cameras))  # one file per camera
    return meta


class _Arrays(dict):
    """Arrays read from ``scene.npz`` (keys without ``prefix``); a missing one is a SchemaError naming the member."""

    def __init__(self, arrays: dict, path: Path, prefix: str = "") -> None:
        super().__init__(arrays)
        self.path, self.prefix = path, prefix

    def __missing__(self, key: str):
        raise SchemaError(
            f"{self.path}: missing array '{self.prefix}{key}'; the file is incomplete, regenerate the dataset"
        )


class SyntheticSource:
    """FrameSource over a generated dataset directory."""

    name = "synthetic"

    def __init__(self, root: str | os.PathLike, rig: str | None = None, skip_bad_frames: bool = False) -> None:
        self.root = _dataset_dir(Path(root))
        meta_path = self.root / "meta.json"
        if not meta_path.exists():
            raise FileNotFoundError(
                f"no synthetic dataset at {self.root} (missing {meta_path}); create it with: "
                + CREATE_HINT.format(root=self.root)
            )
        self.meta = _read_json(meta_path)
        self.rig = rig or _field(self.meta, "rig", meta_path, str)
        if self.rig not in RIGS:
            raise ValueError(f"unknown camera rig '{self.rig}'; available: {sorted(RIGS)}")
        splits_path = self.root / "splits.json"
        if self._bad(splits_path):
            raise FileNotFoundError(f"synthetic dataset file {splits_path} is missing or empty")
        self.splits = _read_json(splits_path)
        for split, names in self.splits.items():
            _string_list(names, split, splits_path)
        self.skip_bad_frames = skip_bad_frames
        self.skipped = 0
        self._frames: dict[str, list[int]] = {}  # scene -> stored frame indices that passed the checks
        self._scene_meta: dict[str, dict] = {}
        for scene in sorted({s for names in self.splits.values() for s in names}):
            self._index_scene(scene)

    def _bad(self, path: Path) -> bool:
        return not path.is_file() or path.stat().st_size == 0

    def _index_scene(self, scene: str) -> None:
        d = self.root / "scenes" / scene
        for path in (d / "scene.json", d / "scene.npz"):
            if self._bad(path):
                raise FileNotFoundError(f"synthetic scene file {path} is missing or empty")
        meta = _read_scene_meta(d / "scene.json")
        expected = [c.name for c in RIGS[self.rig]]
        if meta["cameras"] != expected:
            raise SchemaError(
                f"{d / 'scene.json'}: scene has {len(meta['cameras'])} cameras {meta['cameras']}, "
                f"rig '{self.rig}' expects {len(expected)} {expected}"
            )
        good = []
        for i, files in enumerate(meta["images"]):
            bad = [d / f for f in files if self._bad(d / f)]
            if bad and not self.skip_bad_frames:
                raise FileNotFoundError(
                    f"synthetic image {bad[0]} is missing or empty (pass skip_bad_frames=True to skip such frames)"
                )
            if bad:
                self.skipped += 1
                log.warning("skipping frame %d of %s: bad image %s", i, scene, bad[0])
                continue
            good.append(i)
        self._frames[scene], self._scene_meta[scene] = good, meta

    def scenes(self, split: str) -> list[str]:
        if split not in self.splits:
            raise KeyError(f"unknown split '{split}' in {self.root / 'splits.json'}; have {sorted(self.splits)}")
        return [s for s in self.splits[split] if self._frames.get(s)]

    def num_frames(self, scene: str) -> int:
        return len(self._frames[scene])

    def load_frame(self, scene: str, index: int, with_images: bool = True) -> Frame:
        """Frame ``index`` among the scene's good frames (``Frame.index`` keeps the stored index)."""
        stored = self._frames[scene][index]
        d = self.root / "scenes" / scene
        meta = self._scene_meta[scene]
        path, prefix = d / "scene.npz", f"{stored:03d}/"
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = _Arrays({k[4:]: npz[k] for k in npz.files if k.startswith(prefix)}, path, prefix)
                shared = _Arrays({k: npz[k] for k in ("intrinsics", "cam2ego") if k in npz.files}, path)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
            raise SchemaError(f"cannot read {path} (frame {stored}): {err}") from err
        intr, cam2ego = shared["intrinsics"], shared["cam2ego"]
        files = [d / f for f in meta["images"][stored]]
        images = np.stack([self._read_image(p, tuple(meta["image_size"])) for p in files]) if with_images else None
        cameras = Cameras(
            tuple(meta["cameras"]), intr, cam2ego, tuple(meta["image_size"]), images, tuple(str(p) for p in files)
        )
        return _frame_from_arrays(data, scene, stored, cameras).validate(source=str(d / "scene.npz"))

    @staticmethod
    def _read_image(path: Path, size: tuple[int, int]) -> np.ndarray:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise SchemaError(f"cannot decode image {path}")
        if img.shape[:2] != size:
            raise SchemaError(f"image {path} has size {img.shape[:2]}, meta says {size}")
        return img[..., ::-1].copy()


def _frame_from_arrays(data: dict, scene: str, index: int, cameras: Cameras) -> Frame:
    successors: dict[int, list[int]] = {int(i): [] for i in data["centerline_ids"]}
    for a, b in data["successors"]:
        successors.setdefault(int(a), []).append(int(b))
    polygons = {layer: _unragged(data, f"poly_{layer}") for layer in POLYGON_LAYERS}
    polygon_ids = {layer: data[f"poly_{layer}_ids"] for layer in POLYGON_LAYERS if f"poly_{layer}_ids" in data}
    ego_future = EgoFuture(**{f.name: data[f"ego_{f.name}"] for f in fields(EgoFuture)})
    return Frame(
        token=f"{scene}_{index:03d}",
        scene=scene,
        index=index,
        timestamp=float(data["timestamp"]),
        cameras=cameras,
        ego=EgoState(data["ego2global"], data["velocity"], data["acceleration"], Command(int(data["command"]))),
        agents=Agents(
            data["boxes"], data["velocities"], data["labels"], data["track_ids"], data["future"], data["future_valid"]
        ),
        map=MapData(
            _unragged(data, "lines"),
            data["line_labels"],
            _unragged(data, "centerlines"),
            data["centerline_ids"],
            successors,
            polygons,
            data["route"],
            data["route_lane_ids"],
            data["centerline_roadblock_ids"],
            data["centerline_speed_limits"],
            data["route_roadblock_ids"],
            polygon_ids=polygon_ids,
        ),
        ego_future=ego_future,
    )
