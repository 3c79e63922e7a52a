# @package _global_
# Table 5 ID 2: unified diffusion, no memory.
paradigm:
  name: t5_id2
  layout: unified
  perception: diffusion
  planning: diffusion
memory:
  mode: "off"
ars:
  enabled: true
