model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  monitor: ${optimized_metric}
  mode: max
  save_last: false  # last.ckpt is written by last_checkpoint, at every epoch end
  save_top_k: 1
  auto_insert_metric_name: false
