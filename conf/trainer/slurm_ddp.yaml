# DDP under SLURM (with hydra/launcher=slurm): devices == tasks_per_node, num_nodes == nodes.
# submitit owns requeue (max_num_timeout), so Lightning's own SLURM auto-requeue is switched off.
defaults:
  - ddp
devices: ${hydra:launcher.tasks_per_node}
num_nodes: ${hydra:launcher.nodes}
plugins:
  - _target_: lightning.pytorch.plugins.environments.SLURMEnvironment
    auto_requeue: false
