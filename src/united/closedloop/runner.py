"""Driving routes: every 0.5 s the cameras are rendered from the current ego pose and the driver plans; the
controller follows the plan at the world's 10 Hz; the route criteria run at every step. Results are written
in the leaderboard's JSON layout (statistics_manager.py ``Results.to_json``) so that
``united.metrics.bench2drive`` scores them as it scores CARLA's."""

from __future__ import annotations

import json
import multiprocessing
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from united.closedloop.agents import Driver, build_driver
from united.closedloop.controller import PlanFollower
from united.closedloop.infractions import INFRACTION_KEYS, RouteMonitor
from united.closedloop.routes import RouteSpec, build_route
from united.closedloop.video import RouteVideo
from united.data.schema import FRAME_DT
from united.data.synthetic.groundtruth import SceneGroundTruth
from united.data.synthetic.render import SceneRenderer
from united.data.synthetic.rigs import rig_cameras
from united.data.synthetic.storage import scene_seeds
from united.data.synthetic.traffic import DT
from united.metrics.bench2drive import bench2drive_scores

STEPS_PER_FRAME = int(round(FRAME_DT / DT))
JPEG_QUALITY = 90  # the generated dataset's images (storage.write_scene): the model sees what it trained on


@dataclass(frozen=True)
class DriveSettings:
    rig: str = "nuscenes6"
    image_size: tuple[int, int] = (64, 128)  # rendered camera images (H, W)
    min_timeout: float = 300.0  # RouteTimeoutBehavior.MIN_TIMEOUT
    video_dir: str | None = None


def _camera_images(renderer: SceneRenderer, snap) -> np.ndarray:
    """Rendered views through the dataset's JPEG encoding."""
    out = []
    for im in renderer.render(snap):
        ok, buf = cv2.imencode(".jpg", im[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        out.append(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return np.stack(out)


def drive_route(spec: RouteSpec, driver: Driver, settings: DriveSettings) -> dict:
    """Drive one route to its end (completed, deviated, blocked or timed out); its leaderboard record."""
    wall = time.perf_counter()
    world, route = build_route(spec)
    monitor = RouteMonitor(world, route, settings.min_timeout)
    cameras = rig_cameras(settings.rig, tuple(settings.image_size))
    video = RouteVideo(world, route) if settings.video_dir else None
    renderer = (
        SceneRenderer(world.network, cameras, seed=scene_seeds(spec.dataset_seed, spec.index)[1])
        if driver.needs_images or video
        else None
    )
    truth, follower, start = SceneGroundTruth(world, [], spec.scene), PlanFollower(), world.time
    driver.reset()
    step, plan, plan_pose = 0, None, world.ego_pose
    while not monitor.done:
        if step % STEPS_PER_FRAME == 0:
            snap = world.snapshot()
            truth.snaps = [snap]  # the current frame only: no future is known to the driver
            images = _camera_images(renderer, snap) if renderer else None
            plan, plan_pose = driver.act(truth.frame(0, replace(cameras, images=images))), world.ego_pose.copy()
            if plan is not None:
                follower.set_plan(plan, plan_pose)
            if video:
                video.add(images, world, plan, plan_pose, monitor.events, monitor.completion.value)
        world.step(None if plan is None else follower.command(world.ego_pose, world.ego_v))
        monitor.update()
        step += 1
    record = monitor.record(
        spec.route_id, spec.scene, world.time - start, time.perf_counter() - wall, save_name=driver.name
    )
    if video:
        video.save(Path(settings.video_dir) / f"{spec.route_id}.gif")
    return record


_WORKER: dict = {}


def _init_worker(agent: str | None, ckpt_path: str | None, device: str) -> None:
    import torch

    torch.set_num_threads(1)  # one route per core
    _WORKER["driver"] = build_driver(agent, ckpt_path, device)


def _drive_job(job: tuple[RouteSpec, DriveSettings]) -> dict:
    return drive_route(job[0], _WORKER["driver"], job[1])


def drive_routes(
    specs: list[RouteSpec],
    settings: DriveSettings,
    agent: str | None = None,
    ckpt_path: str | None = None,
    device: str = "cpu",
    workers: int = 1,
    video_routes: int | None = None,
) -> list[dict]:
    """Records of every route in route order; GIFs for the first ``video_routes`` (all when None)."""
    jobs = [
        (s, settings if video_routes is None or i < video_routes else replace(settings, video_dir=None))
        for i, s in enumerate(specs)
    ]
    name = agent or Path(str(ckpt_path)).name
    with tqdm(total=len(jobs), desc=f"closed loop [{name}]", unit="route") as bar:
        if workers > 1:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(workers, _init_worker, (agent, ckpt_path, device)) as pool:
                records = []
                for record in pool.imap(_drive_job, jobs):
                    records.append(record)
                    bar.update()
        else:
            driver, records = build_driver(agent, ckpt_path, device), []
            for spec, job_settings in jobs:
                records.append(drive_route(spec, driver, job_settings))
                bar.update()
    for i, record in enumerate(records):
        record["index"] = i
    return records


def leaderboard_json(records: list[dict], sensors: list[str] | None = None) -> dict:
    """statistics_manager.py ``Results.to_json``: the records, their global record and progress."""
    n = len(records)
    mean = {
        k: round(sum(r["scores"][k] for r in records) / n, 6)
        for k in ("score_composed", "score_route", "score_penalty")
    }
    km = max(sum(r["meta"]["route_length"] / 1000 * r["scores"]["score_route"] / 100 for r in records), 0.001)
    infractions = {
        k: round(sum(len(r["infractions"][k]) for r in records) / km, 3)
        for k in INFRACTION_KEYS
        if k != "outside_route_lanes"
    }
    infractions["outside_route_lanes"] = round(sum(_outside_metres(r) for r in records) / 1000, 3)
    failed = [(r["route_id"], r["index"], r["status"]) for r in records if "Failed" in r["status"]]
    status = "Failed" if failed else "Completed" if any(r["status"] == "Completed" for r in records) else "Perfect"
    global_record = {
        "index": -1,
        "route_id": -1,
        "status": status,
        "infractions": infractions,
        "scores_mean": mean,
        "scores_std_dev": {
            k: round(float(np.std([r["scores"][k] for r in records], ddof=1)), 3) if n > 1 else 0 for k in mean
        },
        "meta": {
            "total_length": sum(r["meta"]["route_length"] for r in records),
            "duration_game": sum(r["meta"]["duration_game"] for r in records),
            "duration_system": sum(r["meta"]["duration_system"] for r in records),
            "exceptions": failed,
        },
    }
    return {
        "_checkpoint": {"global_record": global_record, "progress": [n, n], "records": records},
        "entry_status": "Finished",
        "eligible": True,
        "sensors": sensors or [],
        "values": [],
        "labels": [],
    }


def _outside_metres(record: dict) -> float:
    """Metres outside the route lanes from the record's message (as compute_global_statistics reads it)."""
    messages = record["infractions"]["outside_route_lanes"]
    return float(messages[0].split(" ")[8]) if messages else 0.0


def summary(records: list[dict]) -> dict[str, float]:
    """DS, SR (united.metrics.bench2drive over these routes), mean route completion and infraction penalty,
    and the number of events of each infraction type over all routes."""
    scores = bench2drive_scores(records, n_routes=len(records))
    out = {
        "DS": scores["DS"],
        "SR": scores["SR"],
        "RC": float(np.mean([r["scores"]["score_route"] for r in records])),
        "IS": float(np.mean([r["scores"]["score_penalty"] for r in records])),
        "routes": float(len(records)),
    }
    out.update({f"infractions/{k}": float(sum(len(r["infractions"][k]) for r in records)) for k in INFRACTION_KEYS})
    return out


def write_results(path: str | Path, records: list[dict]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(leaderboard_json(records), indent=2))
    return path
