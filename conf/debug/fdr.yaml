# @package _global_
# One training and one validation batch (Lightning fast_dev_run).
defaults:
  - default
trainer:
  fast_dev_run: true
