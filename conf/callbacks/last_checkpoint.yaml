# checkpoints/last.ckpt is the latest state whatever validation and the monitored metric do: written at the end of
# every epoch, every `every_n_train_steps` optimizer steps (null: epochs only) and when the run is interrupted
last_checkpoint:
  _target_: united.utils.callbacks.LastCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  every_n_train_steps: 100
