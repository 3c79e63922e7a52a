# @package _global_
# Table 4 ID 0: separate perception -> planning, regression for both.
paradigm:
  name: t4_id0
  layout: separate
  perception: regression
  planning: regression
memory:
  mode: ttm
ars:
  enabled: false
