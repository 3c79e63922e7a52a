# Single-node multi-GPU DDP; data.batch_size is the TOTAL batch (split over world_size).
defaults:
  - default
accelerator: gpu
devices: 8
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
sync_batchnorm: true
precision: 16-mixed
# off on CUDA: deterministic kernels cost speed there, and some backward passes have none (PyTorch raises then)
deterministic: false
use_distributed_sampler: false  # the DataModule shards scenes itself (no duplicated eval samples)
