"""Closed-loop baselines on the synthetic world's routes, side by side in one run: the privileged expert,
constant velocity, stationary and (given a path) a checkpoint, with Bench2Drive's DS / SR, route completion,
infraction penalty, infraction counts and the wall time per route. ``--ablations`` adds a column of the checkpoint per
diagnosis of what it is fed (``DriveSettings``): ego status zeroed / without acceleration / the logged expert's,
the memory reset at every frame, or the controller steering along the plan alone (no route target).

    .venv/bin/python benchmarks/bench_closed_loop.py [CKPT] [--routes 12] [--length 200] [--split val] [--workers 2]
        [--ablations zero,no_acceleration,expert,reset_memory,no_route_target]
        [--baselines expert,constant_velocity,stationary]

The baselines do not depend on the checkpoint: ``--baselines ""`` drives the checkpoint alone when its columns were
printed by an earlier run on the same routes.
"""

from __future__ import annotations

import argparse
import time

from united.closedloop.routes import synthetic_routes
from united.closedloop.runner import EGO_STATUS, DriveSettings, drive_routes, summary
from united.utils.records import format_table

SHOWN = (
    "DS",
    "SR",
    "RC",
    "IS",
    "infractions/collisions_vehicle",
    "infractions/collisions_pedestrian",
    "infractions/collisions_layout",
    "infractions/red_light",
    "infractions/outside_route_lanes",
    "infractions/route_dev",
    "infractions/vehicle_blocked",
    "infractions/route_timeout",
)
BASELINES = ("expert", "constant_velocity", "stationary")
ABLATIONS = {
    **{mode: {"ego_status": mode} for mode in EGO_STATUS[1:]},
    "reset_memory": {"reset_memory": True},
    "no_route_target": {"route_target": False},
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt", nargs="?", help="a checkpoint to drive beside the baselines")
    p.add_argument("--routes", type=int, default=12, help="number of routes (scenes of the split)")
    p.add_argument("--length", type=float, default=200.0, help="route length (m)")
    p.add_argument("--split", default="val")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--ablations", default="", help=f"comma-separated, of {list(ABLATIONS)} (with CKPT)")
    p.add_argument("--baselines", default=",".join(BASELINES), help=f"comma-separated, of {list(BASELINES)}")
    args = p.parse_args()
    baselines = [b for b in args.baselines.split(",") if b]
    if set(baselines) - set(BASELINES) or not (baselines or args.ckpt):
        p.error(f"--baselines {baselines}: choose of {list(BASELINES)} (or none, with a checkpoint)")
    ablations = [a for a in args.ablations.split(",") if a]
    unknown = sorted(set(ablations) - set(ABLATIONS))
    if unknown or (ablations and not args.ckpt):
        p.error(f"--ablations {unknown or ablations}: choose of {list(ABLATIONS)}, with a checkpoint")
    specs = synthetic_routes(120, 0, args.split, args.routes, args.length)
    planners = [(name, None, {}) for name in baselines]
    if args.ckpt:
        planners += [("UniTeD", args.ckpt, {})] + [(f"UniTeD {a}", args.ckpt, ABLATIONS[a]) for a in ablations]
    columns = {}
    for name, ckpt, fed in planners:
        rig, size = "nuscenes6", (64, 128)
        if ckpt:
            from united.drive import camera_settings
            from united.utils.checkpoint import read_checkpoint, stored_config

            rig, size = camera_settings(stored_config(read_checkpoint(ckpt), ckpt))
        start = time.perf_counter()
        records = drive_routes(
            specs, DriveSettings(rig, size, **fed), agent=None if ckpt else name, ckpt_path=ckpt, workers=args.workers
        )
        scores = summary(records)
        columns[name] = {
            **{k.split("/")[-1]: scores[k] for k in SHOWN},
            "wall s / route": (time.perf_counter() - start) / len(specs),
        }
    print(f"{len(specs)} routes of {args.length:.0f} m, synthetic {args.split} scenes, {args.workers} worker(s)")
    print(format_table(columns))


if __name__ == "__main__":
    main()
