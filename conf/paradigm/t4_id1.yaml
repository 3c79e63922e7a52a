# @package _global_
# Table 4 ID 1: Sep, Perc Regr, Plan Diff; memory with TTM and ARS as the full model (Table 5 ID 4, Table 6 ID 1).
paradigm:
  name: t4_id1
  layout: separate
  perception: regression
  planning: diffusion
memory:
  mode: ttm
ars:
  enabled: true
