# @package _global_
# Table 5 ID 1 = Table 4 ID 2 (the same numbers, one model): unified Regr, memory queue, TTM "-", no ARS.
paradigm:
  name: t5_id1
  layout: unified
  perception: regression
  planning: regression
memory:
  mode: raw
ars:
  enabled: false
