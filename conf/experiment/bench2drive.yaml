# @package _global_
# The paper's Bench2Drive setting (6 cameras, decoupled path / speed planning): +experiment=bench2drive
defaults:
  - /setting/paper
  - override /data: bench2drive
  - override /model: bench2drive
  - override /anchors: bench2drive
  - _self_
tags: [bench2drive, paper]
model:
  net:
    num_views: 6
optimized_metric: val/l2_avg
