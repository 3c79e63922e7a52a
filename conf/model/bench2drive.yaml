# Bench2Drive flavour: decoupled path (20 x 1 m) + 3 s trajectory / speed planning, open-loop metrics
defaults:
  - base
  - _self_
_target_: united.systems.Bench2DriveSystem
net:
  planning_flavour: path_speed
