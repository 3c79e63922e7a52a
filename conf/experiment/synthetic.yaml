# @package _global_
# The paper-scale model on the synthetic world (8-camera NAVSIM-like rig at 640x352): +experiment=synthetic
defaults:
  - override /model/net: paper
  - override /backbone: resnet34
  - override /anchors: synthetic_paper
  - override /trainer: gpu
tags: [synthetic, paper]
data:
  n_hist: 3
  image_hw: [352, 640]
  batch_size: 64
  num_workers: 8
  prepare:
    rig: navsim8
    scenes: 400
trainer:
  max_epochs: 100
memory:
  queue_len: 3
