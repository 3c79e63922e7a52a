# @package _global_
# Table 5 ID 2: unified Diff, no memory, no TTM; ARS as the full model (Table 6 ID 1).
paradigm:
  name: t5_id2
  layout: unified
  perception: diffusion
  planning: diffusion
memory:
  mode: "off"
ars:
  enabled: true
