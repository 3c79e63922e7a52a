_target_: lightning.pytorch.trainer.Trainer
default_root_dir: ${paths.output_dir}
min_epochs: 1
max_epochs: 100
accelerator: cpu
devices: 1
num_nodes: 1
precision: 32-true
# validation (PDMS etc.) every n epochs
check_val_every_n_epoch: 1
num_sanity_val_steps: 0
gradient_clip_val: 25.0
log_every_n_steps: 10
# torch.use_deterministic_algorithms: on CPU the backward of advanced indexing (the gathers of the deformable
# attention, x[idx] with repeated indices) accumulates in parallel in a varying order unless this is on, so two runs
# of one config would differ in the last bits (PyTorch's reproducibility notes); GPU presets switch it off
deterministic: true
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
enable_progress_bar: true
enable_model_summary: true
