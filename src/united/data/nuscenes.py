"""nuScenes loader through the official devkit (``NuScenes``, ``NuScenesMap``, ``create_splits_scenes``).

Frames are the 2 Hz key frames (samples) of each scene. The reference ego pose of a sample is that of its
``LIDAR_TOP`` sample_data. Each camera is captured slightly earlier or later, so its extrinsics are motion
compensated into the reference ego frame: cam2ego = inv(ego2global_ref) @ ego2global_cam @ sensor2ego_cam.
Ego velocity/acceleration come from the key-frame poses (nuScenes has no per-sample ego state; see
``sources.ego_motion``); the command is derived from the future pose (``sources.command_from_future``).
Categories map to AGENT_CLASSES with the devkit's ``category_to_detection_name``; categories it leaves out
(animals, bicycle racks, debris ...) are dropped as in the official detection eval. Attributes: the annotation's
one ``attribute_tokens`` entry (none: -1), read as the devkit's ``load_gt``, so AAE / NDS are the devkit's.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point
from shapely.ops import unary_union

from united.data.geometry import rotate_vectors, transform_boxes, wrap_angle
from united.data.schema import AGENT_CLASSES, MAP_CLASSES, Agents, Cameras, EgoState, Frame, MapData
from united.data.sources import (
    DEFAULT_BEV_RANGE,
    DataError,
    ImageReader,
    SkipCounter,
    SkippingSource,
    TrackFrame,
    agent_futures,
    command_from_future,
    crop_lines,
    ego_future,
    ego_motion,
    local_polygons,
    quaternion_to_matrix,
    rigid,
    stable_track_id,
    warn_once,
)
from united.metrics.detection import ATTRIBUTES, attribute_name, predicted_attributes

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
REFERENCE_CHANNEL = "LIDAR_TOP"
MAP_QUERY_RADIUS_M = 80.0
TRACKING_CLASSES = ("bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck")  # tracking_nips_2019


def _pose(record: dict) -> np.ndarray:
    return rigid(quaternion_to_matrix(record["rotation"]), record["translation"])


def _read_json(path: Path):
    """A nuScenes table or split file; undecodable or truncated content is a DataError naming the file."""
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: not valid JSON ({err})") from None


class NuScenesSource(SkippingSource):
    """FrameSource over a nuScenes version folder; ``split`` is an official name (train, val, mini_train ...)
    or a custom split of ``<dataroot>/<version>/splits.json``."""

    name = "nuscenes"

    def __init__(
        self,
        root: str,
        version: str = "v1.0-trainval",
        bev_range=DEFAULT_BEV_RANGE,
        skip_bad_frames: bool = False,
        verbose: bool = False,
        image_hw: tuple[int, int] | None = None,
        image_cache: int = 32,
        decode_device: str = "cpu",
    ):
        from nuscenes.nuscenes import NuScenes

        if not Path(root, version).is_dir():
            raise DataError(f"{Path(root, version)}: nuScenes version folder not found (options root, version)")
        self.root, self.version, self.bev_range = Path(root), version, tuple(bev_range)
        try:
            self.nusc = NuScenes(version=version, dataroot=str(root), verbose=verbose)
        except (json.JSONDecodeError, UnicodeDecodeError):  # the devkit's error names no table: find it
            for table in sorted(Path(root, version).glob("*.json")):
                _read_json(table)
            raise
        self.skips = SkipCounter(self.name, skip_bad_frames)
        self.images = ImageReader(image_hw, image_cache, decode_device)  # served size, cache, decoder: see its doc
        self._scene_by_name = {s["name"]: s for s in self.nusc.scene}
        self._maps: dict[str, object] = {}

    # ------------------------------------------------------------ FrameSource
    def scenes(self, split: str) -> list[str]:
        from nuscenes.utils.splits import create_splits_scenes, get_scenes_of_custom_split

        official = create_splits_scenes()
        if split in official:
            names = [n for n in official[split] if n in self._scene_by_name]
        else:
            custom = self.root / self.version / "splits.json"
            if not custom.is_file() or split not in _read_json(custom):
                raise DataError(f"nuScenes: split '{split}' is neither official nor in {custom}")
            names = get_scenes_of_custom_split(split, self.nusc)
        missing = [n for n in names if n not in self._scene_by_name]
        if missing:
            raise DataError(
                f"{self.root / self.version}/scene.json: split '{split}' names unknown scene '{missing[0]}'"
            )
        return [n for n in names if self._usable(n)]

    def num_frames(self, scene: str) -> int:
        return len(self._samples(scene))

    def load_frame(self, scene: str, index: int, with_images: bool = True) -> Frame:
        samples = self._samples(scene)
        sample = samples[index]
        ego2globals, times = self._poses(scene)
        future = ego_future(ego2globals, index)
        vel, acc = ego_motion(ego2globals, times, index)
        ego = EgoState(ego2globals[index], vel, acc, command_from_future(future))
        frame = Frame(
            token=sample["token"],
            scene=scene,
            index=index,
            timestamp=sample["timestamp"] * 1e-6,
            cameras=self._cameras(sample, ego2globals[index], with_images),
            ego=ego,
            agents=self._agents(samples, ego2globals, index),
            map=self._map(scene, ego2globals[index]),
            ego_future=future,
        )
        return frame.validate(source=f"{self.root / self.version} sample {sample['token']}")

    # ------------------------------------------------------------ scene index
    def _usable(self, scene: str) -> bool:
        try:
            for s in self._samples(scene):
                missing = [c for c in (*CAMERAS, REFERENCE_CHANNEL) if c not in s["data"]]
                if missing:
                    raise DataError(
                        f"{self.root / self.version}/sample_data.json: sample {s['token']} has no "
                        f"key frame for channel '{missing[0]}'"
                    )
        except DataError as e:
            self.skips.handle(e)
            return False
        return True

    @functools.lru_cache(maxsize=64)
    def _samples(self, scene: str) -> list[dict]:
        if scene not in self._scene_by_name:
            raise KeyError(f"nuScenes: unknown scene '{scene}'")
        out, token = [], self._scene_by_name[scene]["first_sample_token"]
        while token:
            out.append(self.nusc.get("sample", token))
            token = out[-1]["next"]
        return out

    @functools.lru_cache(maxsize=64)
    def _poses(self, scene: str) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4, 4) reference ego2global and (N,) seconds of the scene's key frames."""
        sd = [self.nusc.get("sample_data", s["data"][REFERENCE_CHANNEL]) for s in self._samples(scene)]
        poses = np.stack([_pose(self.nusc.get("ego_pose", d["ego_pose_token"])) for d in sd])
        return poses, np.asarray([d["timestamp"] * 1e-6 for d in sd])

    # ------------------------------------------------------------ frame parts
    def _cameras(self, sample: dict, ego2global: np.ndarray, with_images: bool) -> Cameras:
        sds = [self.nusc.get("sample_data", sample["data"][c]) for c in CAMERAS]
        g2e = np.linalg.inv(ego2global)
        cam2ego, intrinsics = [], []
        for sd in sds:
            cal = self.nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            cam2ego.append(g2e @ _pose(self.nusc.get("ego_pose", sd["ego_pose_token"])) @ _pose(cal))
            intrinsics.append(np.asarray(cal["camera_intrinsic"], np.float32))
        paths = tuple(str(self.root / sd["filename"]) for sd in sds)
        stored = (int(sds[0]["height"]), int(sds[0]["width"]))
        images = (
            self.images.read(paths, tuple(f"sample_data[{c}].filename" for c in CAMERAS), stored)
            if with_images
            else None
        )
        return Cameras(
            CAMERAS,
            self.images.intrinsics(np.stack(intrinsics), stored),
            np.stack(cam2ego).astype(np.float32),
            self.images.size(stored),
            images,
            paths,
        )

    def _annotations(self, sample: dict) -> tuple[list[dict], np.ndarray]:
        """Annotation records kept (mapped to AGENT_CLASSES) and their labels."""
        from nuscenes.eval.detection.utils import category_to_detection_name

        anns, labels = [], []
        for tok in sample["anns"]:
            ann = self.nusc.get("sample_annotation", tok)
            name = category_to_detection_name(ann["category_name"])
            if name is not None:
                anns.append(ann)
                labels.append(AGENT_CLASSES.index(name))
        return anns, np.asarray(labels, np.int64)

    def _agents(self, samples: list[dict], ego2globals: np.ndarray, index: int) -> Agents:
        anns, labels = self._annotations(samples[index])
        if not anns:
            return Agents.empty()
        g2e = np.linalg.inv(ego2globals[index])
        glob = np.array(
            [
                [*a["translation"], a["size"][1], a["size"][0], a["size"][2], np.arctan2(*_yaw_sin_cos(a["rotation"]))]
                for a in anns
            ]
        )  # size is w, l, h
        boxes = transform_boxes(glob, g2e)
        vel = np.nan_to_num(np.stack([self.nusc.box_velocity(a["token"])[:2] for a in anns]))
        tids = np.asarray([stable_track_id(a["instance_token"]) for a in anns], np.int64)
        attributes = np.asarray([self._attribute(a) for a in anns], np.int64)
        later = []
        for s in samples[index + 1 :]:
            nxt, _ = self._annotations(s)
            later.append(
                TrackFrame(
                    np.asarray([stable_track_id(a["instance_token"]) for a in nxt], np.int64),
                    np.asarray([a["translation"][:2] for a in nxt], np.float64).reshape(-1, 2),
                )
            )
        fut, valid = agent_futures(tids, later, g2e)
        return Agents(
            boxes.astype(np.float32), rotate_vectors(vel, g2e).astype(np.float32), labels, tids, fut, valid, attributes
        )

    def _attribute(self, ann: dict) -> int:
        """ATTRIBUTES index of an annotation, -1 without; the devkit's load_gt allows at most one."""
        tokens = ann["attribute_tokens"]
        if len(tokens) > 1:
            raise DataError(
                f"{self.root / self.version}/sample_annotation.json: annotation {ann['token']} has "
                f"{len(tokens)} attribute_tokens (the devkit allows at most one)"
            )
        name = self.nusc.get("attribute", tokens[0])["name"] if tokens else None
        if name is not None and name not in ATTRIBUTES:
            raise DataError(
                f"{self.root / self.version}/attribute.json: unknown attribute '{name}' (annotation {ann['token']})"
            )
        return -1 if name is None else ATTRIBUTES.index(name)

    def _map(self, scene: str, ego2global: np.ndarray) -> MapData:
        location = self.nusc.get("log", self._scene_by_name[scene]["log_token"])["location"]
        if location not in self._maps:
            path = self.root / "maps" / "expansion" / f"{location}.json"
            self._maps[location] = _VectorMap(self.root, location) if path.is_file() else None
            if self._maps[location] is None:
                warn_once(f"nusc-no-map-{location}", f"nuScenes: no map expansion {path}: map task disabled")
        if self._maps[location] is None:
            return MapData(available=False)
        return self._maps[location].query(ego2global, self.bev_range)


def _yaw_sin_cos(q_wxyz) -> tuple[float, float]:
    r = quaternion_to_matrix(q_wxyz)
    return r[1, 0], r[0, 0]


class _VectorMap:
    """MapTR-style vector GT from the map expansion: dividers (road + lane dividers), ped crossings
    (polygon rings), road boundaries (rings of the union of road segments and lanes)."""

    def __init__(self, root: Path, location: str):
        from nuscenes.map_expansion.map_api import NuScenesMap

        m = NuScenesMap(dataroot=str(root), map_name=location)

        def polygons(layer: str) -> np.ndarray:
            return np.asarray([m.extract_polygon(r["polygon_token"]) for r in getattr(m, layer)], dtype=object)

        self.lanes, self.crossings, self.carparks = polygons("lane"), polygons("ped_crossing"), polygons("carpark_area")
        road = unary_union([*polygons("road_segment"), *self.lanes])
        rings = [r for p in getattr(road, "geoms", [road]) for r in (p.exterior, *p.interiors)]
        self.lines = {
            "lane_divider": [m.extract_line(r["line_token"]) for r in m.road_divider + m.lane_divider],
            "ped_crossing": [p.exterior for p in self.crossings],
            "road_boundary": rings,
        }
        self.lines = {k: np.asarray(v, dtype=object) for k, v in self.lines.items()}
        self.drivable = np.asarray(
            [m.extract_polygon(t) for r in m.drivable_area for t in r["polygon_tokens"]], dtype=object
        )

    def query(self, ego2global: np.ndarray, bev_range) -> MapData:
        region = Point(ego2global[0, 3], ego2global[1, 3]).buffer(MAP_QUERY_RADIUS_M)

        def near(geoms: np.ndarray) -> list:
            return list(geoms[shapely.intersects(geoms, region)]) if len(geoms) else []

        lines, labels = [], []
        for cls, geoms in self.lines.items():
            found = [np.asarray(g.coords)[:, :2] for g in near(geoms)]
            lines += found
            labels += [MAP_CLASSES.index(cls)] * len(found)
        lines, labels = crop_lines(lines, labels, ego2global, bev_range)
        polygons = {
            "drivable_area": self.drivable,
            "lane": self.lanes,
            "crosswalk": self.crossings,
            "carpark": self.carparks,
        }
        return MapData(
            lines=lines,
            line_labels=labels,
            available=True,
            polygons={k: local_polygons(near(v), ego2global) for k, v in polygons.items()},
        )


# ---------------------------------------------------------------- submissions


def nuscenes_results(
    predictions: dict[str, dict], ego2global: dict[str, np.ndarray], tracking: bool = False, meta: dict | None = None
) -> dict:
    """Official detection (or tracking: its 7 classes only) result JSON from ego-frame predictions.

    ``predictions[sample_token]``: ``boxes`` (N, 7) x, y, z, l, w, h, yaw, ``velocities`` (N, 2), ``labels`` (N,)
    into AGENT_CLASSES, ``scores`` (N,), and for tracking ``track_ids`` (N,). ``ego2global`` holds every sample
    of the evaluated split (samples without predictions get an empty list, as the eval requires)."""
    results = {}
    for token, e2g in ego2global.items():
        p = predictions.get(token)
        keep = (
            []
            if p is None
            else [
                i
                for i in range(len(p["boxes"]))
                if not tracking or AGENT_CLASSES[int(p["labels"][i])] in TRACKING_CLASSES
            ]
        )
        results[token] = [_box_record(token, e2g, p, i, tracking) for i in keep]
    meta = meta or {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    return {"meta": meta, "results": results}


def _box_record(token: str, e2g: np.ndarray, p: dict, i: int, tracking: bool) -> dict:
    box = transform_boxes(np.asarray(p["boxes"][i : i + 1], np.float64), e2g)[0]
    vel = rotate_vectors(np.asarray(p["velocities"][i], np.float64), e2g)
    name = AGENT_CLASSES[int(p["labels"][i])]
    half = wrap_angle(box[6]) / 2
    rec = {
        "sample_token": token,
        "translation": box[:3].tolist(),
        "size": [box[4], box[3], box[5]],
        "rotation": [float(np.cos(half)), 0.0, 0.0, float(np.sin(half))],
        "velocity": vel.tolist(),
    }
    if tracking:
        rec.update(tracking_id=str(int(p["track_ids"][i])), tracking_name=name, tracking_score=float(p["scores"][i]))
    else:
        attr = p["attributes"][i] if "attributes" in p else predicted_attributes([p["labels"][i]], vel[None])[0]
        rec.update(detection_name=name, detection_score=float(p["scores"][i]), attribute_name=attribute_name(attr))
    return rec


def write_nuscenes_results(
    path: str | os.PathLike, predictions: dict[str, dict], ego2global: dict[str, np.ndarray], tracking: bool = False
) -> None:
    Path(path).write_text(json.dumps(nuscenes_results(predictions, ego2global, tracking)))
