defaults:
  - model_checkpoint
  - last_checkpoint
  - lr_monitor
  - progress_bar
  - _self_
