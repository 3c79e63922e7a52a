# @package _global_
# The paper's NAVSIM v1 setting (PDMS): python -m united.train +experiment=navsim_v1
defaults:
  - /setting/paper
  - override /data: navsim
  - override /anchors: navsim
  - _self_
tags: [navsim, v1, paper]
