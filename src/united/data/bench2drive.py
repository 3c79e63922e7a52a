"""Bench2Drive loader: clip folders ``{Scenario}_{Town}_Route{id}_Weather{id}`` with ``anno/%05d.json.gz`` at 10 Hz
(sampled every 5th frame, 2 Hz, as Bench2DriveZoo) and ``camera/rgb_*/%05d.jpg``, read as Bench2Drive's collector
writes them (``tools/data_collect.py``) and as Bench2DriveZoo's converter reads them (``mmcv/datasets/prepare_B2D.py``).

Axes. CARLA is left-handed (x forward, y right, z up; yaw in degrees, clockwise seen from above). We flip y
(``L = diag(1, -1, 1)``): a CARLA point (x, y, z) is (x, -y, z) here and a CARLA yaw of +90 degrees (facing
+y_carla, i.e. to the right) is -pi/2. Poses/matrices M in CARLA axes become L M L.
Ego pose: the vehicle origin, ``L inv(world2ego) L`` of the ego box (the actor transform, as the converter's
``world2ego``; its boxes, ego futures and map are all in frames fixed to that transform). The anno ``x, y`` is
not used: the collector writes the GNSS position there, and its GNSS is mounted 1.4 m behind the vehicle origin.
Cameras: ``cam2ego`` in the anno is UE4 camera axes (x forward, y right, z up) -> CARLA ego axes, so ours is
L @ cam2ego @ C with C the OpenCV -> UE4 camera axes swap (``stand_to_ue4_rotate``).
Boxes: ``center`` + ``extent`` (half sizes: x length, y width, z height); heading from ``world2vehicle`` /
``world2ped`` / ``world2sign`` with ``rotation[2]`` as fallback. Boxes more than 10 m above or below the ego are
dropped (the converter's ``FILTER_Z_SHRESHOLD``); its camera-visibility filter needs the depth images and is not
reproduced. Classes: see ``agent_class``. Velocity as the converter: vehicles ``speed`` along their heading;
walkers (CARLA reports no walker speed) the displacement from the previous 10 Hz frame x 10 along their heading;
props none. Commands: ``command_near`` (RoadOption) -> Command.
Map (optional): ``maps_root/<Town>.npz`` with ``<class>_points`` (M, 2) CARLA world xy and ``<class>_offsets``
(K + 1,) polyline starts, for class in MAP_CLASSES; without it the map task is disabled.
"""

from __future__ import annotations

import functools
import gzip
import json
import re
import zlib
from pathlib import Path

import numpy as np

from united.data.geometry import rotate_vectors, transform_boxes, transform_points, wrap_angle
from united.data.schema import AGENT_CLASSES, MAP_CLASSES, Agents, Cameras, Command, EgoState, Frame, MapData
from united.data.sources import (
    DEFAULT_BEV_RANGE,
    DataError,
    SkipCounter,
    SkippingSource,
    TrackFrame,
    agent_futures,
    crop_lines,
    ego_future,
    jpeg_hw,
    read_image,
    require,
    warn_once,
)

RAW_HZ, SAMPLE_INTERVAL = 10, 5
CAMERAS = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
CLIP_NAME = re.compile(r"^(?P<scenario>[A-Za-z0-9]+)_(?P<town>Town\w+?)_Route(?P<route>\d+)_Weather(?P<weather>\d+)$")
L = np.diag([1.0, -1.0, 1.0, 1.0])
CV_TO_UE4 = np.array([[0.0, 0, 1, 0], [1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
# CARLA RoadOption -> Command: lane follow counts as straight, lane changes as their side.
ROAD_OPTION = {
    -1: Command.UNKNOWN,
    1: Command.LEFT,
    2: Command.RIGHT,
    3: Command.STRAIGHT,
    4: Command.STRAIGHT,
    5: Command.LEFT,
    6: Command.RIGHT,
}
# Driving vehicles: ``base_type`` -> AGENT_CLASSES (vans are cars as in nuScenes).
VEHICLE_CLASS = {
    "car": "car",
    "van": "car",
    "truck": "truck",
    "bus": "bus",
    "motorcycle": "motorcycle",
    "bicycle": "bicycle",
}
# Parked vehicles (``state: static``) carry no base_type; their ``type_id`` is the mesh path, kept by the collector
# when it names one of these folders (``get_actor_filter_vehicle``); checked in this order ("Car" is also in
# "Carla", so the path is read after "/Game/Carla/").
PARKED_CLASS = {"Truck": "truck", "Bus": "bus", "Motorcycle": "motorcycle", "Bicycle": "bicycle", "Car": "car"}
# ``class: traffic_sign`` entries are the collector's speed limits, stops, yields, warnings, debris and cones
# (``get_actor_filter_traffic_sign``). The Zoo's NameMapping: cones and warning props -> traffic_cone; debris ->
# "others", never evaluated; signs have no AGENT_CLASSES class.
PROP_CONE = ("cone", "warning")
NOT_AGENTS = ("traffic.speed_limit", "traffic.stop", "traffic.yield", "static.prop.dirtdebris")
MAX_DZ = 10.0
ANNO_KEYS = ("speed", "acceleration", "command_near", "bounding_boxes", "sensors")
BOX_KEYS = ("class", "id", "location", "center", "extent")


def camera_to_ego(cam2ego_ue4) -> np.ndarray:
    """(4, 4) OpenCV camera -> our ego axes, from the collector's UE4 camera -> CARLA ego matrix."""
    return L @ np.asarray(cam2ego_ue4, np.float64) @ CV_TO_UE4


def carla_yaw(deg: float) -> float:
    """CARLA yaw (degrees, left-handed) -> our yaw (radians, counter-clockwise)."""
    return float(wrap_angle(-np.deg2rad(deg)))


def agent_class(box: dict, where: str) -> str | None:
    """AGENT_CLASSES name of a box; None for non-agents (the ego, lights, signs, debris); DataError when unknown."""
    kind, type_id = box["class"], str(box.get("type_id", ""))
    if kind in ("ego_vehicle", "traffic_light"):
        return None
    if kind == "walker":
        return "pedestrian"
    if kind == "vehicle" and box.get("state") == "static":
        mesh = type_id.split("/Game/Carla/")[-1]
        found = next((name for folder, name in PARKED_CLASS.items() if folder in mesh), None)
        if found:
            return found
    elif kind == "vehicle" and box.get("base_type") in VEHICLE_CLASS:
        return VEHICLE_CLASS[box["base_type"]]
    if kind == "traffic_sign" and any(p in type_id for p in PROP_CONE):
        return "traffic_cone"
    if kind == "traffic_sign" and type_id.startswith(NOT_AGENTS):
        return None
    raise DataError(
        f"{where}: box id {box.get('id')} has unknown class '{kind}' / base_type "
        f"'{box.get('base_type')}' (type_id '{type_id}')"
    )


class Bench2DriveSource(SkippingSource):
    """FrameSource over Bench2Drive clips under ``root`` (``root/v1/<clip>`` or ``root/<clip>``).

    ``split_file``: a Bench2DriveZoo split JSON (``{"train": [clip, ...], "val": [...]}``, clip names may carry
    a ``v1/`` prefix); without it every clip belongs to the single split ``all``."""

    name = "bench2drive"

    def __init__(
        self,
        root: str,
        split_file: str | None = None,
        maps_root: str | None = None,
        bev_range=DEFAULT_BEV_RANGE,
        min_frames: int = 4,
        skip_bad_frames: bool = False,
    ):
        self.root = Path(root)
        self.split_file, self.maps_root = split_file, maps_root
        self.bev_range, self.min_frames = tuple(bev_range), min_frames
        self.skips = SkipCounter(self.name, skip_bad_frames)
        self._clips: dict[str, Path] = {}
        self._frames: dict[str, list[int]] = {}  # clip -> raw 10 Hz frame numbers kept (2 Hz)
        self._maps: dict[str, dict[str, list[np.ndarray]] | None] = {}

    # ------------------------------------------------------------ FrameSource
    def scenes(self, split: str) -> list[str]:
        folders = {
            p.name: p
            for p in sorted([*self.root.glob("*"), *self.root.glob("v1/*")])
            if p.is_dir() and CLIP_NAME.match(p.name)
        }
        if self.split_file:
            if not Path(self.split_file).is_file():
                raise DataError(f"{self.split_file}: split file not found (option split_file)")
            splits = json.loads(Path(self.split_file).read_text())
            if split not in splits:
                raise DataError(f"{self.split_file}: no split '{split}' (has {sorted(splits)})")
            names = [Path(n).name for n in splits[split]]
        elif split == "all":
            names = list(folders)
        else:
            raise DataError(f"Bench2DriveSource: split '{split}' needs option split_file (only 'all' without it)")
        out = []
        for n in names:
            if n not in folders:
                raise DataError(f"{self.root}: clip '{n}' of split '{split}' not found")
            try:
                self._index(n, folders[n])
            except DataError as e:
                self.skips.handle(e)
                continue
            out.append(n)
        return out

    def num_frames(self, scene: str) -> int:
        return len(self._frames[scene])

    def load_frame(self, scene: str, index: int, with_images: bool = True) -> Frame:
        raws = self._frames[scene]
        anno = self._anno(scene, raws[index])
        ego2globals = np.stack([self._ego2global(scene, r) for r in raws])
        e2g = ego2globals[index]
        ego = EgoState(
            e2g,
            np.array([anno["speed"] or 0.0, 0.0], np.float32),
            np.array([anno["acceleration"][0], -anno["acceleration"][1]], np.float32),
            self._command(anno, scene, raws[index]),
        )
        frame = Frame(
            token=f"{scene}/{raws[index]:05d}",
            scene=scene,
            index=index,
            timestamp=raws[index] / RAW_HZ,
            cameras=self._cameras(scene, raws[index], anno, with_images),
            ego=ego,
            agents=self._agents(scene, raws, index, ego2globals),
            map=self._map(scene, e2g),
            ego_future=ego_future(ego2globals, index),
        )
        return frame.validate(source=str(self._anno_path(scene, raws[index])))

    # ------------------------------------------------------------ reading
    def _index(self, name: str, folder: Path) -> None:
        raw = sorted(int(p.name[:5]) for p in (folder / "anno").glob("*.json.gz"))
        kept = raw[::SAMPLE_INTERVAL]
        if len(kept) < self.min_frames:
            raise DataError(
                f"{folder}: clip has {len(kept)} frames at 2 Hz, shorter than the history window "
                f"({self.min_frames} frames, option min_frames)"
            )
        self._clips[name], self._frames[name] = folder, kept
        for r in kept:  # validate keys, the ego pose and class names up front
            self._ego2global(name, r)
            for b in self._anno(name, r)["bounding_boxes"]:
                agent_class(b, str(self._anno_path(name, r)))

    def _anno_path(self, scene: str, raw: int) -> Path:
        return self._clips[scene] / "anno" / f"{raw:05d}.json.gz"

    @functools.lru_cache(maxsize=256)
    def _anno(self, scene: str, raw: int) -> dict:
        path = self._anno_path(scene, raw)
        try:
            with gzip.open(path, "rt") as fh:
                anno = json.load(fh)
        except (OSError, EOFError, zlib.error, json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DataError(f"{path}: cannot read gzip JSON annotation ({type(e).__name__}: {e})") from e
        require(anno, ANNO_KEYS, str(path))
        for b in anno["bounding_boxes"]:
            require(b, BOX_KEYS, f"{path} bounding_boxes id {b.get('id')}")
        return anno

    def _ego2global(self, scene: str, raw: int) -> np.ndarray:
        where = f"{self._anno_path(scene, raw)}: bounding_boxes"
        box = _ego_box(self._anno(scene, raw), where)
        if "world2ego" not in box:
            raise DataError(f"{where}: the ego_vehicle box has no field 'world2ego'")
        return L @ np.linalg.inv(np.asarray(box["world2ego"], np.float64)) @ L

    def _command(self, anno: dict, scene: str, raw: int) -> Command:
        if anno["command_near"] not in ROAD_OPTION:
            raise DataError(
                f"{self._anno_path(scene, raw)}: field 'command_near' = {anno['command_near']} "
                "is not a CARLA RoadOption"
            )
        return ROAD_OPTION[anno["command_near"]]

    def _cameras(self, scene: str, raw: int, anno: dict, with_images: bool) -> Cameras:
        cams = []
        for c in CAMERAS:
            if c not in anno["sensors"]:
                raise DataError(f"{self._anno_path(scene, raw)}: missing field 'sensors.{c}'")
            cams.append(anno["sensors"][c])
        paths = tuple(str(self._clips[scene] / "camera" / f"rgb_{c[4:].lower()}" / f"{raw:05d}.jpg") for c in CAMERAS)
        images = (
            np.stack([read_image(p, f"camera/rgb_{c[4:].lower()}") for p, c in zip(paths, CAMERAS)])
            if with_images
            else None
        )
        size = images.shape[1:3] if images is not None else jpeg_hw(paths[0])
        cam2ego = np.stack([camera_to_ego(c["cam2ego"]) for c in cams])
        return Cameras(
            CAMERAS,
            np.stack([np.asarray(c["intrinsic"], np.float32) for c in cams]),
            cam2ego.astype(np.float32),
            tuple(int(s) for s in size),
            images,
            paths,
        )

    @functools.lru_cache(maxsize=64)
    def _global_boxes(self, scene: str, raw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
        """Agents of a raw frame in our global axes: boxes (N, 7), speeds (N,), labels, ids, walker flags."""
        where = str(self._anno_path(scene, raw))
        anno = self._anno(scene, raw)
        ego_z = _ego_box(anno, f"{where}: bounding_boxes")["location"][2]
        rows, speed, labels, ids, walker = [], [], [], [], []
        for b in anno["bounding_boxes"]:
            name = agent_class(b, where)
            if name is None or abs(b["location"][2] - ego_z) > MAX_DZ:
                continue
            cx, cy, cz = b["center"]
            ex, ey, ez = b["extent"]
            rows.append([cx, -cy, cz, 2 * ex, 2 * ey, 2 * ez, _heading(b)])
            speed.append(float(b.get("speed") or 0.0) if b["class"] == "vehicle" else 0.0)
            labels.append(AGENT_CLASSES.index(name))
            ids.append(int(b["id"]))
            walker.append(b["class"] == "walker")
        return (
            np.asarray(rows, np.float64).reshape(-1, 7),
            np.asarray(speed, np.float64),
            np.asarray(labels, np.int64),
            np.asarray(ids, np.int64),
            walker,
        )

    def _walker_speed(self, scene: str, raw: int, boxes: np.ndarray, ids: np.ndarray, walker: list) -> np.ndarray:
        """(N,) walker speeds: displacement from the previous raw frame x 10 Hz (0 where unseen there), as the
        converter (the first frame of a clip has no previous one)."""
        speed = np.zeros(len(ids))
        if not any(walker) or raw == 0 or not self._anno_path(scene, raw - 1).is_file():
            return speed
        pb, _, _, pid, _ = self._global_boxes(scene, raw - 1)
        pos = {int(i): b[:2] for i, b in zip(pid, pb)}
        for k, (i, is_walker) in enumerate(zip(ids, walker)):
            if is_walker and int(i) in pos:
                speed[k] = np.linalg.norm(boxes[k, :2] - pos[int(i)]) * RAW_HZ
        return speed

    def _agents(self, scene: str, raws: list[int], index: int, ego2globals: np.ndarray) -> Agents:
        boxes, speed, labels, ids, walker = self._global_boxes(scene, raws[index])
        if not len(boxes):
            return Agents.empty()
        speed = np.where(walker, self._walker_speed(scene, raws[index], boxes, ids, walker), speed)
        vel = speed[:, None] * np.stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6])], 1)
        g2e = np.linalg.inv(ego2globals[index])
        # futures by the full 3-D pose, as the converter's world2lidar @ npc2world: centres moved here, not at z = 0
        later = [
            TrackFrame(i, transform_points(b[:, :3], g2e)[:, :2])
            for b, _, _, i, _ in (self._global_boxes(scene, r) for r in raws[index + 1 :])
        ]
        fut, valid = agent_futures(ids, later, np.eye(4))
        return Agents(
            transform_boxes(boxes, g2e).astype(np.float32),
            rotate_vectors(vel, g2e).astype(np.float32),
            labels,
            ids,
            fut,
            valid,
        )

    def _map(self, scene: str, ego2global: np.ndarray) -> MapData:
        town = CLIP_NAME.match(scene)["town"]
        if town not in self._maps:
            path = Path(self.maps_root, f"{town}.npz") if self.maps_root else None
            self._maps[town] = load_town_map(path) if path and path.is_file() else None
            if self._maps[town] is None:
                warn_once(
                    f"b2d-no-map-{town}",
                    f"Bench2Drive: no map file for {town} (option maps_root, <Town>.npz): map task disabled",
                )
        if self._maps[town] is None:
            return MapData(available=False)
        lines = [pl for cls in MAP_CLASSES for pl in self._maps[town][cls]]
        labels = [k for k, cls in enumerate(MAP_CLASSES) for _ in self._maps[town][cls]]
        lines, labels = crop_lines(lines, labels, ego2global, self.bev_range)
        return MapData(lines=lines, line_labels=labels, available=True)


def _ego_box(anno: dict, where: str) -> dict:
    box = next((b for b in anno["bounding_boxes"] if b["class"] == "ego_vehicle"), None)
    if box is None:
        raise DataError(f"{where}: no box of class 'ego_vehicle'")
    return box


def _heading(box: dict) -> float:
    """Our global yaw of a CARLA box: from its world->actor matrix when given, else rotation[2]."""
    for key in ("world2vehicle", "world2ped", "world2sign"):
        if key in box:
            fwd = np.linalg.inv(np.asarray(box[key], np.float64))[:3, 0]  # actor x axis in CARLA world
            return float(np.arctan2(-fwd[1], fwd[0]))
    return carla_yaw(box["rotation"][2])


def load_town_map(path: Path) -> dict[str, list[np.ndarray]]:
    """Polylines per MAP_CLASSES class in our global axes from a ``<Town>.npz`` (CARLA world xy)."""
    with np.load(path, allow_pickle=False) as z:
        out = {}
        for cls in MAP_CLASSES:
            if f"{cls}_points" not in z or f"{cls}_offsets" not in z:
                raise DataError(f"{path}: missing arrays '{cls}_points' / '{cls}_offsets'")
            pts, off = z[f"{cls}_points"] * [1.0, -1.0], z[f"{cls}_offsets"]
            out[cls] = [pts[a:b] for a, b in zip(off[:-1], off[1:])]
    return out
