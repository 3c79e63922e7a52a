# python -m united.eval +experiment=... ckpt_path=PATH   |   python -m united.eval agent=constant_velocity
defaults:
  - _self_
  - data: synthetic
  - backbone: resnet18
  - anchors: synthetic
  - diffusion: truncated
  - ars: paper
  - memory: ttm
  - paradigm: unitd
  - model: navsim
  - logger: null
  - trainer: cpu
  - paths: default
  - hydra: default
  - optional local: default
  - ablation: null

task_name: eval
tags: [dev]
seed: 0
# a checkpoint to evaluate, or null when `agent` names a baseline planner
ckpt_path: null
# null (the checkpoint's model) | expert | constant_velocity | stationary
agent: null
# split to evaluate on
split: val
# write a NAVSIM leaderboard submission (token -> 8 poses) next to metrics.json
submission: false
