# Single-node multi-GPU DDP; data.batch_size is the TOTAL batch (split over world_size).
defaults:
  - gpu
devices: 8
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
sync_batchnorm: true
use_distributed_sampler: false  # the DataModule shards scenes itself (no duplicated eval samples)
