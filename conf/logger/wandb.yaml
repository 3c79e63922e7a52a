# Offline by default (no network needed); `logger.wandb.offline=false` syncs to the server.
wandb:
  _target_: lightning.pytorch.loggers.wandb.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: united
  name: ${task_name}
  group: ${paradigm.name}
  tags: ${tags}
  log_model: false
