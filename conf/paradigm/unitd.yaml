# @package _global_
# UniTeD (Table 4 ID 4 = Table 5 ID 4 = Table 6 ID 1): unified layout, diffusion perception and planning; memory
# and ARS come from their own groups (defaults: memory=ttm, ars=paper), so `memory=raw` or `ars=off` still apply.
# The ablation presets (t4_*, t5_*, t6_*) pin memory and ARS to their table row.
paradigm:
  name: unitd
  layout: unified
  perception: diffusion
  planning: diffusion
