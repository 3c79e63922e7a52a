# @package _global_
# Table 4 ID 4 = Table 5 ID 4 = Table 6 ID 1 (UniTeD); memory and ARS from their groups (memory=ttm, ars=paper).
paradigm:
  name: unitd
  layout: unified
  perception: diffusion
  planning: diffusion
