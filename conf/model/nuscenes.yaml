# nuScenes flavour: detection, tracking, map, motion, open-loop planning L2 / collision
defaults:
  - navsim
  - _self_
_target_: united.systems.NuScenesSystem
pdm_version: null
score_workers: null
