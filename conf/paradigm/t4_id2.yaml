# @package _global_
# Table 4 ID 2 = Table 5 ID 1 (the same numbers, one model): Uni, Regr / Regr, memory queue, TTM "-", no ARS.
paradigm:
  name: t4_id2
  layout: unified
  perception: regression
  planning: regression
memory:
  mode: raw
ars:
  enabled: false
