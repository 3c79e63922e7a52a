# Multi-node DDP: launch one process per GPU on every node (torchrun or SLURM srun).
defaults:
  - ddp
num_nodes: 4
