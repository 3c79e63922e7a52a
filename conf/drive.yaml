# python -m united.drive agent=expert|constant_velocity|stationary   |   python -m united.drive ckpt_path=PATH
# The planner drives the synthetic world in closed loop; route records (leaderboard JSON), metrics.json and a
# GIF per route go to the run directory. +experiment=... composes as for united.eval (the checkpoint must match).
defaults:
  - _self_
  - routes: synthetic_val
  - data: synthetic
  - backbone: resnet18
  - anchors: synthetic
  - diffusion: truncated
  - ars: paper
  - memory: ttm
  - paradigm: unitd
  - model: navsim
  - paths: default
  - hydra: default
  - optional local: default

task_name: drive
tags: [dev]
seed: 0
# a checkpoint to drive, or null when `agent` names a baseline
ckpt_path: null
# null (the checkpoint's model) | expert (the world's privileged driver) | constant_velocity | stationary
agent: null
# routes driven in parallel processes (each loads the checkpoint once)
workers: 1
# GIFs of the first `video_routes` routes (null: every route; 0: none)
video_routes: 1
device: cpu
# diagnosis (united.closedloop.runner.DriveSettings): the ego velocity / acceleration the planner is fed,
# measured | zero | no_acceleration | expert (the logged expert's at the same time); reset_memory: every frame anew
ego_status: measured
reset_memory: false
# steer towards the route's next key point where the plan turns more (Bench2DriveZoo); false: the plan alone
route_target: true
