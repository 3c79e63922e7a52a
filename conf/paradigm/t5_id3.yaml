# @package _global_
# Table 5 ID 3: unified Diff, memory queue, no TTM (the raw queue); ARS as the full model (Table 6 ID 1).
paradigm:
  name: t5_id3
  layout: unified
  perception: diffusion
  planning: diffusion
memory:
  mode: raw
ars:
  enabled: true
