"""On-disk format (no pickle): ``root/meta.json``, ``root/splits.json`` and per scene
``scenes/<scene>/scene.npz`` (all frame arrays, keys ``<frame>/<field>``), ``scene.json`` and
``images/<frame>_<camera>.jpg``. Written deterministically: same seed -> same bytes."""

from __future__ import annotations

import io
import json
import logging
import multiprocessing
import os
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from united.data.schema import (POLYGON_LAYERS, Agents, Cameras, Command, EgoFuture, EgoState, Frame, MapData,
                                SchemaError)
from united.data.synthetic.groundtruth import Ranges, SceneGroundTruth
from united.data.synthetic.render import RenderConfig, SceneRenderer
from united.data.synthetic.rigs import RIGS, rig_cameras
from united.data.synthetic.world import World, WorldConfig, simulate

log = logging.getLogger(__name__)
FORMAT_VERSION = 2  # bumped whenever the generator changes what a (settings, seed) pair produces
CREATE_HINT = "python -m united.data.synthetic --out {root} --scenes 48 --seed 0"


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
    out = {"timestamp": np.float64(f.timestamp), "command": np.int64(f.ego.command),
           "ego2global": f.ego.ego2global, "velocity": f.ego.velocity, "acceleration": f.ego.acceleration,
           "boxes": f.agents.boxes, "velocities": f.agents.velocities, "labels": f.agents.labels,
           "track_ids": f.agents.track_ids, "future": f.agents.future, "future_valid": f.agents.future_valid,
           "line_labels": f.map.line_labels, "centerline_ids": f.map.centerline_ids,
           "successors": np.array(succ, np.int64).reshape(-1, 2), "route": f.map.route,
           "route_lane_ids": f.map.route_lane_ids, **{f"ego_{k}": v for k, v in vars(f.ego_future).items()},
           **_ragged("lines", f.map.lines, 2), **_ragged("centerlines", f.map.centerlines, 2)}
    for layer in POLYGON_LAYERS:
        out.update(_ragged(f"poly_{layer}", f.map.polygons.get(layer, []), 2))
    return out


def write_scene(root: Path, index: int, settings: DatasetSettings) -> str:
    """Simulate, render and write one scene; its seed depends only on (dataset seed, scene index)."""
    name = scene_name(index)
    seed = np.random.SeedSequence([settings.seed, index])
    world_seed, render_seed = (int(s.generate_state(1)[0]) for s in seed.spawn(2))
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
    meta = {"scene": name, "frames": len(snaps), "cameras": list(cameras.names), "images": images,
            "image_size": list(settings.image_size)}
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
    splits = {"val": names[:n_val], "test": names[n_val:n_val + n_test], "train": names[n_val + n_test:]}
    return {k: sorted(v) for k, v in splits.items()}


def generate_dataset(root: str | os.PathLike, settings: DatasetSettings, workers: int = 1) -> Path:
    """Write a whole dataset; ``meta.json`` goes last, so its presence marks a complete dataset."""
    root = Path(root)
    if settings.rig not in RIGS:
        raise ValueError(f"unknown camera rig '{settings.rig}'; available: {sorted(RIGS)}")
    root.mkdir(parents=True, exist_ok=True)
    jobs = [(root, i, settings) for i in range(settings.scenes)]
    with tqdm(total=len(jobs), desc=f"synthetic scenes -> {root}", unit="scene") as bar:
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
    return root


def ensure_synthetic(root: str | os.PathLike, scenes: int = 48, seed: int = 0, rig: str = "nuscenes6",
                     frames: int = 20, image_size: tuple[int, int] = (96, 192), workers: int = 1) -> Path:
    """Generate the dataset at ``root`` unless it exists; refuse to reuse one made with other settings."""
    root = Path(root)
    settings = DatasetSettings(scenes, seed, rig, frames, tuple(image_size))
    meta_path = root / "meta.json"
    if not meta_path.exists():
        return generate_dataset(root, settings, workers)
    found = json.loads(meta_path.read_text())
    wanted = settings.to_json()
    diff = {k: (found.get(k), v) for k, v in wanted.items() if k != "render" and found.get(k) != v}
    if diff:
        raise ValueError(f"synthetic dataset at {root} was made with other settings (found, requested): {diff}; "
                         f"delete {root} or choose another root")
    return root


# ---------------------------------------------------------------- reading
class SyntheticSource:
    """FrameSource over a generated dataset directory."""

    name = "synthetic"

    def __init__(self, root: str | os.PathLike, rig: str | None = None, skip_bad_frames: bool = False) -> None:
        self.root = Path(root)
        meta_path = self.root / "meta.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"no synthetic dataset at {self.root} (missing {meta_path}); create it with: "
                                    + CREATE_HINT.format(root=self.root))
        self.meta = json.loads(meta_path.read_text())
        self.rig = rig or self.meta["rig"]
        if self.rig not in RIGS:
            raise ValueError(f"unknown camera rig '{self.rig}'; available: {sorted(RIGS)}")
        self.splits = json.loads((self.root / "splits.json").read_text())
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
        meta = json.loads((d / "scene.json").read_text())
        expected = [c.name for c in RIGS[self.rig]]
        if meta["cameras"] != expected:
            raise SchemaError(f"{d / 'scene.json'}: scene has {len(meta['cameras'])} cameras {meta['cameras']}, "
                              f"rig '{self.rig}' expects {len(expected)} {expected}")
        good = []
        for i, files in enumerate(meta["images"]):
            bad = [d / f for f in files if self._bad(d / f)]
            if bad and not self.skip_bad_frames:
                raise FileNotFoundError(f"synthetic image {bad[0]} is missing or empty "
                                        "(pass skip_bad_frames=True to skip such frames)")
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
        try:
            with np.load(d / "scene.npz", allow_pickle=False) as npz:
                data = {k[4:]: npz[k] for k in npz.files if k.startswith(f"{stored:03d}/")}
                intr, cam2ego = npz["intrinsics"], npz["cam2ego"]
        except (OSError, ValueError, zipfile.BadZipFile, KeyError) as err:
            raise SchemaError(f"cannot read {d / 'scene.npz'} (frame {stored}): {err}") from err
        files = [d / f for f in meta["images"][stored]]
        images = np.stack([self._read_image(p, tuple(meta["image_size"])) for p in files]) if with_images else None
        cameras = Cameras(tuple(meta["cameras"]), intr, cam2ego, tuple(meta["image_size"]), images,
                          tuple(str(p) for p in files))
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
    ego_future = EgoFuture(**{k[4:]: data[k] for k in data if k.startswith("ego_")})
    return Frame(token=f"{scene}_{index:03d}", scene=scene, index=index, timestamp=float(data["timestamp"]),
                 cameras=cameras,
                 ego=EgoState(data["ego2global"], data["velocity"], data["acceleration"], Command(int(data["command"]))),
                 agents=Agents(data["boxes"], data["velocities"], data["labels"], data["track_ids"], data["future"],
                               data["future_valid"]),
                 map=MapData(_unragged(data, "lines"), data["line_labels"], _unragged(data, "centerlines"),
                             data["centerline_ids"], successors, polygons, data["route"], data["route_lane_ids"]),
                 ego_future=ego_future)
