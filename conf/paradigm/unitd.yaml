# @package _global_
# UniTeD (Table 4 ID 4 = Table 5 ID 4 = Table 6 ID 1): unified layout, diffusion perception and planning, TTM, ARS.
paradigm:
  name: unitd
  layout: unified
  perception: diffusion
  planning: diffusion
memory:
  mode: ttm
ars:
  enabled: true
