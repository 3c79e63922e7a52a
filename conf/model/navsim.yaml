# NAVSIM flavour (the default, also used on synthetic data): trajectory planning, PDMS (v1) / EPDMS (v2)
defaults:
  - net: cpu
_target_: united.systems.NavsimSystem
pdm_version: v1
score_workers: 1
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
