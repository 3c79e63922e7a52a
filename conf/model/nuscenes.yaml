# nuScenes flavour: detection, tracking, map, motion, open-loop planning L2 / collision
defaults:
  - base
  - _self_
_target_: united.systems.NuScenesSystem
