# @package _global_
# The paper's nuScenes setting (6 cameras; perception, motion and open-loop planning): +experiment=nuscenes
defaults:
  - override /data: nuscenes
  - override /model: nuscenes
  - override /model/net: paper
  - override /backbone: resnet34
  - override /anchors: nuscenes
  - override /trainer: ddp
tags: [nuscenes, paper]
backbone:
  pretrained: true  # ImageNet weights via timm as every peer; offline: backbone.pretrained=/path/to/weights.safetensors
data:
  n_hist: 3
  image_hw: [352, 640]
  batch_size: 64
  num_workers: 8
model:
  net:
    num_views: 6
trainer:
  max_epochs: 100
optimized_metric: val/NDS
baselines: []
memory:
  queue_len: 3
