# @package _global_
# Table 4 ID 3: unified, regression perception, diffusion planning.
paradigm:
  name: t4_id3
  layout: unified
  perception: regression
  planning: diffusion
memory:
  mode: ttm
ars:
  enabled: true
