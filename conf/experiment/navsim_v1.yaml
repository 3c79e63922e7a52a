# @package _global_
# The paper's NAVSIM v1 setting: python -m united.train +experiment=navsim_v1
# ResNet-34 at 640x352, 8 cameras, 6 blocks, 900/100/24 anchors, truncation 50/1000, 2 DDIM steps (m=10) from t=8,
# ARS thresholds of the appendix, AdamW lr 4e-4, total batch 64, 100 epochs.
defaults:
  - override /data: navsim
  - override /model/net: paper
  - override /backbone: resnet34
  - override /anchors: navsim
  - override /trainer: ddp
tags: [navsim, v1, paper]
backbone:
  pretrained: true  # ImageNet weights via timm as every peer; offline: backbone.pretrained=/path/to/weights.safetensors
data:
  n_hist: 3
  image_hw: [352, 640]
  batch_size: 64
  num_workers: 8
trainer:
  max_epochs: 100
model:
  pdm_version: v1
  score_workers: 1  # PDM scoring processes per rank (fork); raise on machines with spare cores
memory:
  queue_len: 3
