"""Driving routes: every 0.5 s the cameras are rendered from the current ego pose and the driver plans; the
controller follows the plan at the world's 10 Hz, steering at the route's next key point where the official
controller does; the route criteria run at every step. Results are written in the leaderboard's JSON layout
(statistics_manager.py ``Results.to_json``) so that ``united.metrics.bench2drive`` scores them as it scores CARLA's."""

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
from united.closedloop.controller import PIDController, Plan, PlanFollower
from united.closedloop.infractions import INFRACTION_KEYS, RouteMonitor
from united.closedloop.routes import RouteSpec, build_route
from united.closedloop.video import RouteVideo
from united.data.schema import FRAME_DT, Frame
from united.data.synthetic.groundtruth import SceneGroundTruth
from united.data.synthetic.render import SceneRenderer
from united.data.synthetic.rigs import rig_cameras
from united.data.synthetic.storage import scene_seeds
from united.data.synthetic.traffic import DT
from united.data.synthetic.world import World
from united.metrics.bench2drive import bench2drive_scores

STEPS_PER_FRAME = int(round(FRAME_DT / DT))
JPEG_QUALITY = 90  # the generated dataset's images (storage.write_scene): the model sees what it trained on
STOP_SPEED = PIDController().brake_speed  # a plan slower than this is a stop: the controller brakes


EGO_STATUS = ("measured", "zero", "no_acceleration", "expert")


@dataclass(frozen=True)
class DriveSettings:
    """``ego_status`` and ``reset_memory`` are diagnoses of what the driver is fed: the ego's measured velocity
    and acceleration (the default), zeros, the velocity alone, or the velocity and acceleration the logged expert
    has at the same time of the same scene (a twin world the expert drives); the memory carried from frame to
    frame (the default) or reset at every frame. ``route_target``: the controller's steering override towards the
    route's next key point, as Bench2DriveZoo's (the default), or the plan alone."""

    rig: str = "nuscenes6"
    image_size: tuple[int, int] = (64, 128)  # rendered camera images (H, W)
    min_timeout: float = 300.0  # RouteTimeoutBehavior.MIN_TIMEOUT
    video_dir: str | None = None
    ego_status: str = "measured"
    reset_memory: bool = False
    route_target: bool = True

    def __post_init__(self) -> None:
        if self.ego_status not in EGO_STATUS:
            raise ValueError(f"ego_status={self.ego_status!r}: choose one of {list(EGO_STATUS)}")


def _camera_images(renderer: SceneRenderer, snap) -> np.ndarray:
    """Rendered views through the dataset's JPEG encoding."""
    out = []
    for im in renderer.render(snap):
        ok, buf = cv2.imencode(".jpg", im[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        out.append(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return np.stack(out)


def fed_ego_status(frame: Frame, mode: str, expert: World | None = None) -> Frame:
    """``frame`` with the ego velocity and acceleration of ``DriveSettings.ego_status``."""
    if mode == "measured":
        return frame
    velocity, acceleration = frame.ego.velocity, np.zeros(2, np.float32)
    if mode == "zero":
        velocity = np.zeros(2, np.float32)
    elif mode == "expert":
        snap = expert.snapshot()
        velocity, acceleration = snap.ego_velocity.astype(np.float32), snap.ego_acceleration.astype(np.float32)
    return replace(frame, ego=replace(frame.ego, velocity=velocity, acceleration=acceleration))


def frame_record(frame: Frame, plan: Plan | None, driver: Driver, stop_speed: float = STOP_SPEED) -> dict:
    """What a driver was fed and planned at one frame: the ego status, the command, the plan's desired speed
    (as the controller reads it), its reach and first waypoint, and the driver's own ``info`` (a checkpoint's
    candidate scores)."""
    record = {
        "time": round(float(frame.timestamp), 3),
        "fed_speed": float(frame.ego.velocity[0]),
        "fed_acceleration": float(frame.ego.acceleration[0]),
        "command": int(frame.ego.command),
    }
    if plan is not None:
        record["plan_speed"] = plan.desired_speed()
        record["plan_length"] = float(np.linalg.norm(plan.aim_points()[-1]))
        record["first_waypoint"] = float(np.linalg.norm(plan.trajectory[0, :2]))
        if hasattr(driver, "info"):
            record.update(driver.info(stop_speed))
    return record


def drive_route(spec: RouteSpec, driver: Driver, settings: DriveSettings, frames: list | None = None) -> dict:
    """Drive one route to its end (completed, deviated, blocked or timed out); its leaderboard record. ``frames``,
    when given, receives a ``frame_record`` per planning frame."""
    wall = time.perf_counter()
    world, route = build_route(spec)
    expert = build_route(spec)[0] if settings.ego_status == "expert" else None
    monitor = RouteMonitor(world, route, settings.min_timeout)
    cameras = rig_cameras(settings.rig, tuple(settings.image_size))
    video = RouteVideo(world, route) if settings.video_dir else None
    renderer = (
        SceneRenderer(world.network, cameras, seed=scene_seeds(spec.dataset_seed, spec.index)[1])
        if driver.needs_images or video
        else None
    )
    truth, follower, route_planner, start = (
        SceneGroundTruth(world, [], spec.scene),
        PlanFollower(),
        route.planner(),
        world.time,
    )
    driver.reset()
    step, plan, plan_pose, log = 0, None, world.ego_pose, None
    while not monitor.done:
        if step % STEPS_PER_FRAME == 0:
            snap = world.snapshot()
            truth.snaps = [snap]  # the current frame only: no future is known to the driver
            images = _camera_images(renderer, snap) if renderer else None
            frame = fed_ego_status(truth.frame(0, replace(cameras, images=images)), settings.ego_status, expert)
            if settings.reset_memory:
                driver.reset()
            plan, plan_pose = driver.act(frame), world.ego_pose.copy()
            if plan is not None:
                follower.set_plan(plan, plan_pose)
            if frames is not None:
                # brake: share of the frame's world steps with the brake on, summed while they run
                log = {**frame_record(frame, plan, driver), "speed": world.ego_v, "acceleration": world.ego_a}
                log["brake"] = 0.0
                frames.append(log)
            if video:
                video.add(images, world, plan, plan_pose, monitor.events, monitor.completion.value)
        if plan is not None:
            # the box centre: where the route points lie
            target = route_planner.step(world.ego_box()[:2])[0] if settings.route_target else None
            world.step(follower.command(world.ego_pose, world.ego_v, target))
        else:
            world.step()
        if expert is not None:
            expert.step()
        if log is not None and plan is not None:
            log["brake"] += follower.last.brake / STEPS_PER_FRAME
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


def _drive_job(job: tuple[RouteSpec, DriveSettings, bool]) -> tuple[dict, list | None]:
    return _drive_logged(job[0], _WORKER["driver"], job[1], job[2])


def _drive_logged(spec: RouteSpec, driver: Driver, settings: DriveSettings, log: bool) -> tuple[dict, list | None]:
    frames = [] if log else None
    record = drive_route(spec, driver, settings, frames)
    for f in frames or []:
        f["route_id"] = spec.route_id
    return record, frames


def drive_routes(
    specs: list[RouteSpec],
    settings: DriveSettings,
    agent: str | None = None,
    ckpt_path: str | None = None,
    device: str = "cpu",
    workers: int = 1,
    video_routes: int | None = None,
    frames: list | None = None,
) -> list[dict]:
    """Records of every route in route order; GIFs for the first ``video_routes`` (all when None); ``frames``,
    when given, receives every route's ``frame_record``s (each with its ``route_id``) in route order."""
    jobs = [
        (
            s,
            settings if video_routes is None or i < video_routes else replace(settings, video_dir=None),
            frames is not None,
        )
        for i, s in enumerate(specs)
    ]
    name = agent or Path(str(ckpt_path)).name
    with tqdm(total=len(jobs), desc=f"closed loop [{name}]", unit="route") as bar:
        if workers > 1:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(workers, _init_worker, (agent, ckpt_path, device)) as pool:
                results = []
                for result in pool.imap(_drive_job, jobs):
                    results.append(result)
                    bar.update()
        else:
            driver, results = build_driver(agent, ckpt_path, device), []
            for job in jobs:
                results.append(_drive_logged(job[0], driver, *job[1:]))
                bar.update()
    records = [record for record, _ in results]
    for i, record in enumerate(records):
        record["index"] = i
    if frames is not None:
        frames += [f for _, route_frames in results for f in route_frames]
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
