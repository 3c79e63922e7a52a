# python -m united.train [+experiment=navsim_v1] [group=option ...] [key=value ...]
# Order matters: later entries override earlier ones; `experiment` is deliberately NOT listed here,
# so experiments are added with `+experiment=NAME` (Hydra's documented pattern).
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
  - callbacks: default
  - logger: csv
  - trainer: cpu
  - paths: default
  - hydra: default
  - optional local: default
  - debug: null
  - hparams_search: null
  - ablation: null

task_name: train
tags: [dev]
seed: 0
train: true
# evaluate the best (or last) checkpoint on the test split after fitting
test: true
# print the metric table of the trained model next to these baseline planners
baselines: [constant_velocity, expert]
ckpt_path: null
# metric returned to sweepers (Optuna, ...)
optimized_metric: val/pdms
# a run directory that already holds another run's checkpoints / metrics.json is refused unless resuming from it;
# overwrite=true removes them first
overwrite: false
