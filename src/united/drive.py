"""Closed-loop driving on the synthetic world with the CARLA leaderboard's criteria and Bench2Drive's Driving
Score: ``python -m united.drive agent=expert`` or ``python -m united.drive ckpt_path=PATH``. Writes the route
records (``results.json``, leaderboard layout), ``metrics.json`` and GIFs into the run directory."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from united.closedloop.routes import synthetic_routes
from united.closedloop.runner import DriveSettings, drive_routes, summary, write_results
from united.utils.records import format_table, write_metrics

log = logging.getLogger(__name__)
AGENTS = ("expert", "constant_velocity", "stationary")


def camera_settings(cfg: DictConfig) -> tuple[str, tuple[int, int]]:
    """Rig and image size the planner was trained with (the synthetic world's ``data.prepare``)."""
    rig = OmegaConf.select(cfg, "data.prepare.rig", default="nuscenes6")
    return rig, tuple(int(v) for v in cfg.data.image_hw)


def drive(cfg: DictConfig) -> dict[str, float]:
    if cfg.get("agent") and cfg.agent not in AGENTS:
        raise ValueError(f"agent={cfg.agent!r}: choose one of {list(AGENTS)} (or ckpt_path=PATH)")
    camera_cfg = cfg
    if cfg.get("ckpt_path") and not cfg.get("agent"):
        from united.utils.checkpoint import check_compatible, read_checkpoint, stored_config

        camera_cfg = stored_config(read_checkpoint(cfg.ckpt_path), cfg.ckpt_path)
        check_compatible(camera_cfg, cfg, cfg.ckpt_path)
    rig, image_size = camera_settings(camera_cfg)
    r = cfg.routes
    specs = synthetic_routes(r.scenes, r.seed, r.split, r.n, r.length)
    out_dir = Path(cfg.paths.output_dir)
    settings = DriveSettings(
        rig,
        image_size,
        float(r.min_timeout),
        str(out_dir / "videos") if cfg.video_routes != 0 else None,
        ego_status=str(cfg.ego_status),
        reset_memory=bool(cfg.reset_memory),
        route_target=bool(cfg.route_target),
    )
    records = drive_routes(
        specs,
        settings,
        agent=cfg.get("agent"),
        ckpt_path=cfg.get("ckpt_path"),
        device=cfg.device,
        workers=int(cfg.workers),
        video_routes=cfg.video_routes,
    )
    print(f"route records written to {write_results(out_dir / 'results.json', records)}")
    metrics = {f"closedloop/{k}": v for k, v in summary(records).items()}
    name = cfg.agent or "UniTeD"
    print(format_table({name: {k.split("/", 1)[-1]: v for k, v in metrics.items()}}))
    print(f"metrics written to {write_metrics(out_dir, metrics)}")
    return metrics


@hydra.main(version_base="1.3", config_path="../../conf", config_name="drive")
def main(cfg: DictConfig) -> None:
    drive(cfg)


if __name__ == "__main__":
    main()
