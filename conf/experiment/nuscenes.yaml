# @package _global_
# The paper's nuScenes setting (6 cameras; perception, motion and open-loop planning): +experiment=nuscenes
defaults:
  - /setting/paper
  - override /data: nuscenes
  - override /model: nuscenes
  - override /anchors: nuscenes
  - _self_
tags: [nuscenes, paper]
model:
  net:
    num_views: 6
optimized_metric: val/NDS
baselines: []
