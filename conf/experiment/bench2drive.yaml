# @package _global_
# The paper's Bench2Drive setting (6 cameras, decoupled path / speed planning): +experiment=bench2drive
defaults:
  - override /data: bench2drive
  - override /model: bench2drive
  - override /model/net: paper
  - override /backbone: resnet34
  - override /anchors: bench2drive
  - override /trainer: ddp
tags: [bench2drive, paper]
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
optimized_metric: val/l2_avg
memory:
  queue_len: 3
