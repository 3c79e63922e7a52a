# @package _global_
# Overfit a few batches: the loss must go towards zero.
defaults:
  - default
trainer:
  max_epochs: 50
  overfit_batches: 2
  check_val_every_n_epoch: 1000
