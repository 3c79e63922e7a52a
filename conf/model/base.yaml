# Shared by every flavour (navsim, bench2drive, nuscenes): the network preset, optimiser and schedule.
defaults:
  - net: cpu
seed: ${seed}
backbone_lr_mult: 0.5
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 4.0e-4
  weight_decay: 1.0e-3
scheduler:
  _target_: united.systems.schedules.warmup_cosine
  _partial_: true
  warmup_steps: 500
