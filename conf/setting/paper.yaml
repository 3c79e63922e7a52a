# @package _global_
# The paper's training setting, shared by the experiments (conf/experiment/*.yaml compose it and add their data):
# the paper-size network, ResNet-34 with ImageNet weights at 640x352, 3 history frames (the memory queue follows),
# total batch 64 over 8 GPUs, 100 epochs (AdamW lr 4e-4, truncation 50/1000, 2 DDIM steps from t = 8 and the
# appendix's ARS thresholds are the defaults of conf/model/base.yaml, conf/diffusion and conf/ars).
defaults:
  - override /model/net: paper
  - override /backbone: resnet34
  - override /trainer: ddp
backbone:
  pretrained: true  # ImageNet weights via timm as every peer; offline: backbone.pretrained=/path/to/weights.safetensors
data:
  n_hist: 3
  image_hw: [352, 640]
  batch_size: 64
  num_workers: 8
trainer:
  max_epochs: 100
