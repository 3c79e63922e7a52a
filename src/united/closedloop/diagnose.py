"""Why a checkpoint stops in closed loop: its per-frame plans on the routes beside the same checkpoint streamed
over the logged frames of the same scenes (open loop, the expert driving), binned by the ego speed.

    python -m united.closedloop.diagnose CKPT [--routes 6] [--ego-status measured] [--reset-memory] [--out F.json]

A stop plan is one the controller brakes on (desired speed below its 0.4 m/s ``brake_speed``). If the closed
loop stops where the logged frames at the same speed do not, the cause is the loop; if the logged frames stop
too at low fed speed while their expert moves on, the model copies the ego status.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from united.closedloop.agents import ModelDriver
from united.closedloop.controller import waypoint_speed
from united.closedloop.routes import synthetic_routes
from united.closedloop.runner import EGO_STATUS, STOP_SPEED, DriveSettings, drive_routes, frame_record, summary
from united.utils.records import format_table

SPEED_BINS = (0.0, 0.5, 2.0, 5.0, 8.0, np.inf)  # m/s of the fed ego speed


def logged_frames(driver: ModelDriver, source, scenes: list[str]) -> list[dict]:
    """``frame_record`` of every logged frame of ``scenes`` (memory carried within a scene), with the logged
    expert's own desired speed over the same horizon (``expert_speed``)."""
    out = []
    for scene in scenes:
        driver.reset()
        for i in range(source.num_frames(scene)):
            frame = source.load_frame(scene, i)
            record = frame_record(frame, driver.act(frame), driver)
            future = frame.ego_future
            valid = future.poses[future.valid]
            record["expert_speed"] = waypoint_speed(valid) if len(valid) >= 2 else float("nan")
            out.append({**record, "scene": scene, "speed": record["fed_speed"]})
    return out


def speed_table(frames: list[dict]) -> dict[str, dict[str, float]]:
    """Per ego-speed bin: frames, mean plan speed, share of stop plans, mean stop / go candidate scores, and (logged
    frames) the expert's mean speed and its share of stops."""
    speed = np.array([f["speed"] for f in frames])
    table = {}
    for lo, hi in zip(SPEED_BINS[:-1], SPEED_BINS[1:]):
        rows = [f for f, v in zip(frames, speed) if lo <= v < hi]
        if not rows:
            continue
        plan = np.array([r["plan_speed"] for r in rows])
        column = {
            "frames": float(len(rows)),
            "plan speed": float(plan.mean()),
            "stop plans %": 100 * float((plan < STOP_SPEED).mean()),
            "stop score": float(np.mean([r.get("stop_score", np.nan) for r in rows])),
            "go score": float(np.mean([r.get("go_score", np.nan) for r in rows])),
        }
        if "expert_speed" in rows[0]:
            expert = np.array([r["expert_speed"] for r in rows])
            column["expert speed"] = float(np.nanmean(expert))
            column["expert stops %"] = 100 * float((expert[np.isfinite(expert)] < STOP_SPEED).mean())
        table[f"{lo:g}-{hi:g} m/s"] = column
    return table


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt")
    p.add_argument("--routes", type=int, default=6, help="routes (val scenes) driven, and logged scenes streamed")
    p.add_argument("--length", type=float, default=200.0, help="route length (m)")
    p.add_argument("--ego-status", default="measured", choices=EGO_STATUS)
    p.add_argument("--reset-memory", action="store_true", help="a new stream at every frame")
    p.add_argument("--out", help="write every frame record (closed and open loop) to this JSON file")
    args = p.parse_args()

    from hydra.utils import instantiate

    from united.agents.model import ModelPlanner
    from united.drive import camera_settings

    planner = ModelPlanner.from_checkpoint(args.ckpt)
    rig, size = camera_settings(planner.cfg)
    specs = synthetic_routes(120, 0, "val", args.routes, args.length)
    closed: list[dict] = []
    settings = DriveSettings(rig, size, ego_status=args.ego_status, reset_memory=args.reset_memory)
    records = drive_routes(specs, settings, ckpt_path=args.ckpt, frames=closed)
    source = instantiate(planner.cfg.data.source)()
    opened = logged_frames(ModelDriver(planner), source, [s.scene for s in specs])
    print(f"closed loop ({args.ego_status} ego status, memory {'reset' if args.reset_memory else 'carried'}):")
    print(format_table({"UniTeD": summary(records)}))
    for name, frames in (("closed loop", closed), ("logged frames (open loop)", opened)):
        print(f"{name}, by fed ego speed:")
        print(format_table(speed_table(frames)))
    if args.out:
        Path(args.out).write_text(json.dumps({"closed_loop": closed, "logged": opened}, indent=1))
        print(f"frame records written to {args.out}")


if __name__ == "__main__":
    main()
