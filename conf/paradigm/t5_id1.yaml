# @package _global_
# Table 5 ID 1: unified regression with the raw memory queue.
paradigm:
  name: t5_id1
  layout: unified
  perception: regression
  planning: regression
memory:
  mode: raw
ars:
  enabled: false
