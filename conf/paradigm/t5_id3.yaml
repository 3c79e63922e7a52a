# @package _global_
# Table 5 ID 3: unified diffusion with the raw memory queue (no TTM).
paradigm:
  name: t5_id3
  layout: unified
  perception: diffusion
  planning: diffusion
memory:
  mode: raw
ars:
  enabled: true
