# DDP on CPU with gloo: debug distributed code paths (and the test suite) without GPUs.
defaults:
  - default
accelerator: cpu
devices: 2
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: gloo
  find_unused_parameters: false
use_distributed_sampler: false
