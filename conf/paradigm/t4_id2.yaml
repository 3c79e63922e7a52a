# @package _global_
# Table 4 ID 2: unified, regression for both.
paradigm:
  name: t4_id2
  layout: unified
  perception: regression
  planning: regression
memory:
  mode: ttm
ars:
  enabled: false
