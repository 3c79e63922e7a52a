# @package _global_
# NAVSIM v2 (EPDMS): python -m united.train +experiment=navsim_v2
defaults:
  - navsim_v1
  - _self_
tags: [navsim, v2, paper]
model:
  pdm_version: v2
optimized_metric: val/epdms
