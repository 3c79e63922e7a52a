# @package _global_
# The paper-scale model on the synthetic world (8-camera NAVSIM-like rig at 640x352): +experiment=synthetic
defaults:
  - /setting/paper
  - override /anchors: synthetic_paper
  - override /trainer: gpu
  - _self_
tags: [synthetic, paper]
backbone:
  pretrained: false  # from scratch (the paper experiments on real data start from ImageNet)
data:
  prepare:
    rig: navsim8
    scenes: 400
