# NAVSIM flavour (the default, also used on synthetic data): trajectory planning, PDMS (v1) / EPDMS (v2)
defaults:
  - base
  - _self_
_target_: united.systems.NavsimSystem
pdm_version: v1
score_workers: 1  # PDM scoring processes per rank (fork); raise on machines with spare cores
