"""Writer of a tiny dataset in the official nuScenes table format (v1.0 JSON), for the devkit comparisons.

2 scenes x 3 key frames at 2 Hz; every instance is annotated in all 3 samples, so the devkit's centred-difference
GT velocity is defined everywhere. The scenes are named in ``<version>/splits.json`` under ``split`` (the devkit's
custom-split mechanism), so no predefined scene name or version suffix is needed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from united.data.geometry import pose_matrix, rotate_vectors, transform_boxes
from united.data.schema import AGENT_CLASSES
from united.metrics.detection import ATTRIBUTES, BoxSet, attribute_name

# nuScenes category of each of our AGENT_CLASSES used in the fixture (devkit maps them back).
CATEGORY_OF_CLASS: dict[str, str] = {
    "car": "vehicle.car",
    "truck": "vehicle.truck",
    "bus": "vehicle.bus.rigid",
    "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction",
    "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle",
    "bicycle": "vehicle.bicycle",
    "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}
# attributes an annotator may give each class (nuScenes' attribute table; cones and barriers have none)
ATTRIBUTES_OF_CLASS: dict[str, tuple[str, ...]] = {
    "car": ("vehicle.moving", "vehicle.parked", "vehicle.stopped"),
    "truck": ("vehicle.moving", "vehicle.parked"),
    "bus": ("vehicle.moving", "vehicle.stopped"),
    "trailer": ("vehicle.parked",),
    "construction_vehicle": ("vehicle.parked",),
    "motorcycle": ("cycle.with_rider", "cycle.without_rider"),
    "bicycle": ("cycle.with_rider", "cycle.without_rider"),
    "pedestrian": ("pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"),
    "traffic_cone": (),
    "barrier": (),
}


@dataclass
class FixtureSample:
    token: str
    scene: str
    timestamp: int  # µs
    ego2global: np.ndarray  # (4, 4)
    gt_boxes_global: np.ndarray  # (N, 7) x, y, z, l, w, h, yaw
    gt_labels: np.ndarray  # (N,) AGENT_CLASSES index
    gt_instance: list[str] = field(default_factory=list)
    gt_attributes: np.ndarray | None = None  # (N,) ATTRIBUTES index, -1 none


def yaw_to_quaternion(yaw: float) -> list[float]:
    """[w, x, y, z] of a rotation about z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _instances(rng: np.random.Generator, labels: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Start boxes (ego frame of frame 0) and constant velocities of the instances of one scene."""
    sizes = {
        "car": (4.5, 1.9, 1.6),
        "pedestrian": (0.7, 0.7, 1.8),
        "truck": (8.0, 2.5, 3.0),
        "barrier": (2.0, 0.5, 1.0),
        "traffic_cone": (0.4, 0.4, 0.8),
        "bicycle": (1.8, 0.6, 1.4),
    }
    n = len(labels)
    boxes = np.zeros((n, 7))
    boxes[:, 0] = rng.uniform(-25, 25, n)
    boxes[:, 1] = rng.uniform(-20, 20, n)
    boxes[:, 2] = 0.8
    boxes[:, 3:6] = [sizes[AGENT_CLASSES[c]] for c in labels]
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, n)
    vel = rng.uniform(-3, 3, (n, 2))
    return boxes, vel


def build_samples(seed: int = 0, labels: list[int] | None = None) -> list[FixtureSample]:
    """Deterministic scenes: the ego drives forward and turns slightly; agents move at constant velocity."""
    rng = np.random.default_rng(seed)
    attr_rng = np.random.default_rng(seed + 1000)  # its own stream: the boxes of a seed stay what they were
    labels = labels if labels is not None else [0, 0, 5, 5, 1, 9, 8, 7]
    samples = []
    for s in range(2):
        boxes0, vel = _instances(rng, labels)
        start = pose_matrix(100.0 * s + 10, -50.0 * s + 5, 0.3 * s)
        g0 = transform_boxes(boxes0, start)
        for k in range(3):
            ego = start @ pose_matrix(4.0 * k, 0.2 * k, 0.05 * k)
            g = g0.copy()
            g[:, :2] += 0.5 * k * (vel @ start[:2, :2].T)
            choices = [ATTRIBUTES_OF_CLASS[AGENT_CLASSES[c]] for c in labels]
            attrs = np.array([ATTRIBUTES.index(attr_rng.choice(c)) if c else -1 for c in choices])
            samples.append(
                FixtureSample(
                    f"s{s}_{k}",
                    f"scene-{s:04d}",
                    1_500_000_000_000_000 + s * 10**8 + k * 500_000,
                    ego,
                    g,
                    np.array(labels),
                    [f"inst{s}_{i}" for i in range(len(labels))],
                    attrs,
                )
            )
    return samples


def write_nuscenes(
    root: Path, samples: list[FixtureSample], version: str = "v1.0-mini", split: str = "tiny_val"
) -> None:
    """Write the 13 tables, ``splits.json`` and the map PNG under ``root``."""
    (root / version).mkdir(parents=True, exist_ok=True)
    (root / "maps").mkdir(exist_ok=True)
    cv2.imwrite(str(root / "maps" / "tiny.png"), np.zeros((8, 8), np.uint8))
    scenes = sorted({s.scene for s in samples})
    tables: dict[str, list[dict]] = {
        k: []
        for k in ("scene", "sample", "sample_data", "sample_annotation", "instance", "ego_pose", "calibrated_sensor")
    }
    tables["sensor"] = [{"token": "sensor_lidar", "channel": "LIDAR_TOP", "modality": "lidar"}]
    tables["log"] = [
        {
            "token": "log0",
            "logfile": "tiny",
            "vehicle": "v",
            "date_captured": "2020-01-01",
            "location": "boston-seaport",
        }
    ]
    tables["map"] = [
        {"token": "map0", "log_tokens": ["log0"], "category": "semantic_prior", "filename": "maps/tiny.png"}
    ]
    tables["category"] = [{"token": f"cat_{n}", "name": n, "description": n} for n in CATEGORY_OF_CLASS.values()]
    tables["attribute"] = [{"token": f"attr_{a}", "name": a, "description": ""} for a in ATTRIBUTES]
    tables["visibility"] = [{"token": str(i), "level": f"v{i}", "description": ""} for i in range(1, 5)]
    tables["calibrated_sensor"] = [
        {
            "token": "cs_lidar",
            "sensor_token": "sensor_lidar",
            "translation": [0, 0, 1.8],
            "rotation": [1, 0, 0, 0],
            "camera_intrinsic": [],
        }
    ]
    instances: dict[str, list[str]] = {}
    for name in scenes:
        seq = [s for s in samples if s.scene == name]
        tables["scene"].append(
            {
                "token": f"tok_{name}",
                "name": name,
                "description": "",
                "log_token": "log0",
                "nbr_samples": len(seq),
                "first_sample_token": seq[0].token,
                "last_sample_token": seq[-1].token,
            }
        )
        for k, s in enumerate(seq):
            prev, nxt = (seq[k - 1].token if k else ""), (seq[k + 1].token if k + 1 < len(seq) else "")
            tables["sample"].append(
                {"token": s.token, "timestamp": s.timestamp, "scene_token": f"tok_{name}", "prev": prev, "next": nxt}
            )
            yaw = float(np.arctan2(s.ego2global[1, 0], s.ego2global[0, 0]))
            tables["ego_pose"].append(
                {
                    "token": f"ep_{s.token}",
                    "timestamp": s.timestamp,
                    "translation": s.ego2global[:3, 3].tolist(),
                    "rotation": yaw_to_quaternion(yaw),
                }
            )
            tables["sample_data"].append(
                {
                    "token": f"sd_{s.token}",
                    "sample_token": s.token,
                    "ego_pose_token": f"ep_{s.token}",
                    "calibrated_sensor_token": "cs_lidar",
                    "timestamp": s.timestamp,
                    "fileformat": "pcd",
                    "is_key_frame": True,
                    "height": 0,
                    "width": 0,
                    "filename": f"samples/LIDAR_TOP/{s.token}.pcd.bin",
                    "prev": f"sd_{prev}" if prev else "",
                    "next": f"sd_{nxt}" if nxt else "",
                }
            )
            for i, (box, lab, inst) in enumerate(zip(s.gt_boxes_global, s.gt_labels, s.gt_instance)):
                instances.setdefault(inst, [CATEGORY_OF_CLASS[AGENT_CLASSES[lab]]]).append(f"ann_{s.token}_{i}")
    for s in samples:  # annotations, linked along each instance
        attrs = s.gt_attributes if s.gt_attributes is not None else np.full(len(s.gt_instance), -1)
        for i, (box, inst, attr) in enumerate(zip(s.gt_boxes_global, s.gt_instance, attrs)):
            anns = instances[inst][1:]
            k = anns.index(f"ann_{s.token}_{i}")
            tables["sample_annotation"].append(
                {
                    "token": f"ann_{s.token}_{i}",
                    "sample_token": s.token,
                    "instance_token": inst,
                    "visibility_token": "4",
                    "attribute_tokens": [f"attr_{ATTRIBUTES[attr]}"] if attr >= 0 else [],
                    "translation": box[:3].tolist(),
                    "size": [box[4], box[3], box[5]],
                    "rotation": yaw_to_quaternion(box[6]),
                    "prev": anns[k - 1] if k else "",
                    "next": anns[k + 1] if k + 1 < len(anns) else "",
                    "num_lidar_pts": 10,
                    "num_radar_pts": 0,
                }
            )
    for inst, (cat, *anns) in instances.items():
        tables["instance"].append(
            {
                "token": inst,
                "category_token": f"cat_{cat}",
                "nbr_annotations": len(anns),
                "first_annotation_token": anns[0],
                "last_annotation_token": anns[-1],
            }
        )
    for name, rows in tables.items():
        (root / version / f"{name}.json").write_text(json.dumps(rows))
    (root / version / "splits.json").write_text(json.dumps({split: scenes}))


def gt_velocity_global(samples: list[FixtureSample]) -> list[np.ndarray]:
    """Per sample (N, 2) GT velocities as the devkit's ``box_velocity`` (centred difference, one-sided at ends)."""
    out = []
    for s in samples:
        seq = [q for q in samples if q.scene == s.scene]
        k = seq.index(s)
        a, b = seq[max(k - 1, 0)], seq[min(k + 1, len(seq) - 1)]
        dt = 1e-6 * (b.timestamp - a.timestamp)
        out.append((b.gt_boxes_global[:, :2] - a.gt_boxes_global[:, :2]) / dt)
    return out


def ego_frame_gt(samples: list[FixtureSample]) -> list[BoxSet]:
    """GT of each sample in its ego frame, with the devkit's velocities rotated into it; track ids = instances."""
    out = []
    for s, vel in zip(samples, gt_velocity_global(samples)):
        global2ego = np.linalg.inv(s.ego2global)
        out.append(
            BoxSet(
                transform_boxes(s.gt_boxes_global, global2ego),
                rotate_vectors(vel, global2ego),
                s.gt_labels,
                track_ids=np.array(s.gt_instance),
                attributes=s.gt_attributes,
            )
        )
    return out


def noisy_boxes(
    gts: list[BoxSet],
    seed: int,
    drop: float = 0.15,
    xy_sigma: float = 0.9,
    size_jitter: float = 0.2,
    yaw_sigma: float = 0.4,
    vel_sigma: float = 0.5,
    n_fp: int = 3,
    fp_labels: tuple[int, ...] = (0, 5, 1),
    fp_range: float = 30.0,
    score_range: tuple[float, float] = (0.0, 1.0),
) -> list[BoxSet]:
    """Predictions from GT: each box dropped with probability ``drop``, the rest jittered (centre ~ N(0, xy_sigma),
    sizes x U(1 -+ size_jitter), yaw and velocity Gaussian), plus ``n_fp`` car-sized false positives per sample
    (labels drawn from ``fp_labels``, default car / pedestrian / truck) and uniform random scores. The defaults are
    the detection case (some boxes beyond 2 m); the draws keep this order so a seed gives the same boxes."""
    rng = np.random.default_rng(seed)
    out = []
    for g in gts:
        keep = rng.random(len(g)) > drop
        boxes = g.boxes[keep].copy()
        boxes[:, :2] += rng.normal(0, xy_sigma, (len(boxes), 2))
        boxes[:, 3:6] *= rng.uniform(1 - size_jitter, 1 + size_jitter, (len(boxes), 3))
        boxes[:, 6] += rng.normal(0, yaw_sigma, len(boxes))
        vel = g.velocity[keep] + rng.normal(0, vel_sigma, (len(boxes), 2))
        fp = np.column_stack(
            [
                rng.uniform(-fp_range, fp_range, (n_fp, 2)),
                np.full(n_fp, 0.8),
                np.tile([4.0, 1.8, 1.5], (n_fp, 1)),
                rng.uniform(-3, 3, n_fp),
            ]
        )
        labels = np.concatenate([g.labels[keep], rng.choice(fp_labels, n_fp)])
        fp_vel = rng.normal(0, 1, (n_fp, 2))
        out.append(
            BoxSet(
                np.vstack([boxes, fp]), np.vstack([vel, fp_vel]), labels, scores=rng.uniform(*score_range, len(labels))
            )
        )
    return out


def _result_box(s: FixtureSample, box: np.ndarray, vel: np.ndarray) -> dict:
    """Devkit result fields shared by detection and tracking: global translation, [w, l, h], quaternion."""
    g = transform_boxes(box[None], s.ego2global)[0]
    return {
        "sample_token": s.token,
        "translation": g[:3].tolist(),
        "size": [g[4], g[3], g[5]],
        "rotation": yaw_to_quaternion(g[6]),
        "velocity": rotate_vectors(vel, s.ego2global).tolist(),
    }


def write_results(path: Path, samples: list[FixtureSample], preds: list[BoxSet], tracking: bool = False) -> None:
    """Devkit result JSON of ego-frame predictions (detection fields, or tracking fields when ``tracking``)."""
    results = {}
    for s, p in zip(samples, preds):
        rows = []
        for i in range(len(p)):
            row = _result_box(s, p.boxes[i], p.velocity[i])
            name, score = AGENT_CLASSES[p.labels[i]], float(p.scores[i])
            if tracking:
                row.update(tracking_id=str(p.track_ids[i]), tracking_name=name, tracking_score=score)
            else:
                row.update(detection_name=name, detection_score=score, attribute_name=attribute_name(p.attributes[i]))
            rows.append(row)
        results[s.token] = rows
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    path.write_text(json.dumps({"meta": meta, "results": results}))
