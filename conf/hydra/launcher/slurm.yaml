# @package hydra.launcher
# SLURM via submitit: python -m united.train -m hydra/launcher=slurm trainer=ddp +experiment=navsim_v1
# tasks_per_node must equal trainer.devices and nodes must equal trainer.num_nodes (Lightning validates this).
# Requeue is owned by submitit (max_num_timeout) and Lightning's SLURM auto-requeue is off (trainer/slurm_ddp.yaml).
defaults:
  - submitit_slurm
  - _self_
timeout_min: 4320
nodes: 1
tasks_per_node: 8
gpus_per_node: 8
cpus_per_gpu: 8
mem_gb: 480
max_num_timeout: 3
partition: null
account: null
setup: []
