# @package _global_
# Table 6 ID 0: UniTeD (unified Diff / Diff, memory with TTM) without the Anchor Refresh Strategy.
paradigm:
  name: t6_id0
  layout: unified
  perception: diffusion
  planning: diffusion
memory:
  mode: ttm
ars:
  enabled: false
