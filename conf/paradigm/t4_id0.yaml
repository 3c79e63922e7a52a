# @package _global_
# Table 4 ID 0: Sep, Perc Regr, Plan Regr; memory queue without TTM (nothing diffuses: Table 5's "-"), no ARS.
paradigm:
  name: t4_id0
  layout: separate
  perception: regression
  planning: regression
memory:
  mode: raw
ars:
  enabled: false
