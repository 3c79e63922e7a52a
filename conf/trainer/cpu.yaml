defaults:
  - default
accelerator: cpu
devices: 1
# The CPU default: a fixed budget of 3 epochs (396 steps of batch 8 on the 120-scene world), validated once at the
# end. No wall-clock cap: the result must not depend on how busy the machine is.
max_epochs: 3
check_val_every_n_epoch: 3
