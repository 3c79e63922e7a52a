# @package _global_
# Table 4 ID 1: separate perception -> planning, diffusion planning.
paradigm:
  name: t4_id1
  layout: separate
  perception: regression
  planning: diffusion
memory:
  mode: ttm
ars:
  enabled: true
