# @package _global_
# Table 5 ID 0: unified Regr, no memory, TTM "-" (no ARS: nothing diffuses).
paradigm:
  name: t5_id0
  layout: unified
  perception: regression
  planning: regression
memory:
  mode: "off"
ars:
  enabled: false
