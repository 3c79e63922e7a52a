task_name: train
tags:
- synthetic
- study
seed: 1
train: true
test: true
baselines: []
ckpt_path: null
optimized_metric: val/pdms
overwrite: false
data:
  _target_: united.data.datamodule.ClipDataModule
  _convert_: all
  prepare:
    _target_: united.data.synthetic.ensure_synthetic
    _partial_: true
    root: ${data.source.root}
    scenes: 120
    seed: 0
    rig: nuscenes6
    frames: 20
    image_size: ${data.image_hw}
    workers: 2
  source:
    _target_: united.data.synthetic.SyntheticSource
    _partial_: true
    root: ${paths.data_dir}/synthetic/${data.prepare.rig}_${data.image_hw.0}x${data.image_hw.1}_n${data.prepare.scenes}_s${data.prepare.seed}
  batch_size: 8
  num_workers: 2
  pin_memory: false
  n_hist: 1
  n_future: 8
  image_hw:
  - 128
  - 256
  image_stride: 32
  bev_range:
  - -30.0
  - 30.0
  - -15.0
  - 15.0
  perception_range:
  - -50.0
  - 50.0
  - -50.0
  - 50.0
  max_agents: 64
  max_map: 64
  augment: false
  seed: ${seed}
  splits:
    train: train
    val: val
    test: test
  skip_bad_frames: null
backbone:
  name: resnet18
  pretrained: false
anchors:
  name: synthetic
  counts:
    agent: 48
    map: 24
    plan: 16
    path: 8
    traj: 8
  files:
    agent: ${paths.data_dir}/anchors/${anchors.name}/agent_${anchors.counts.agent}.npy
    map: ${paths.data_dir}/anchors/${anchors.name}/map_${anchors.counts.map}.npy
    plan: ${paths.data_dir}/anchors/${anchors.name}/plan_${anchors.counts.plan}.npy
diffusion:
  _target_: united.model.diffusion.TruncatedDiffusion
  num_train_timesteps: 1000
  beta_schedule: scaled_linear
  beta_start: 0.0001
  beta_end: 0.02
  train_trunc: 50
  infer_start: 8
  inference_steps: 2
  total_steps: 20
ars:
  enabled: true
  detection: 0.3
  map: 0.45
  motion: 0.3
  planning: 0.3
memory:
  mode: ttm
  queue_len: ${data.n_hist}
paradigm:
  name: unitd
  layout: unified
  perception: diffusion
  planning: diffusion
model:
  net:
    _target_: united.model.UniTeD
    _convert_: all
    anchors: ${anchors.files}
    planning_flavour: trajectory
    backbone: ${backbone}
    diffusion: ${diffusion}
    paradigm: ${paradigm}
    memory: ${memory}
    ars: ${ars}
    dim: 64
    num_blocks: 2
    num_heads: 4
    num_views: 6
    num_levels: 3
    image_hw: ${data.image_hw}
    memory_topk:
      agent: 16
      map: 8
      plan: 4
      path: 4
      traj: 4
    decoder:
      ffn_ratio: 2.0
      num_freqs: 4
      motion_modes: 6
      motion_horizon: 12
      num_learnable_pts: 2
      map_offsets: 1
      map_heights:
      - -0.5
      - 0.0
      - 0.5
      plan_heights:
      - 0.0
      - 0.5
      attn_dropout: 0.1
    refine_from: anchor
    ego_status: full
    ego_dropout: 0.0
    unroll_prob: 0.5
    normalizer:
      bev_range:
      - -50.0
      - 50.0
      - -50.0
      - 50.0
      z_range:
      - -5.0
      - 5.0
      size_range:
      - 0.1
      - 20.0
      vel_max: 20.0
      map_range:
      - -30.0
      - 30.0
      - -15.0
      - 15.0
      plan_range:
      - -1.2
      - 55.7
      - -20.0
      - 26.0
      path_range:
      - -2.0
      - 22.0
      - -20.0
      - 20.0
    loss_weights:
      det/cls: 2.0
      det/box: 0.25
      det/cns: 1.0
      det/yns: 1.0
      map/cls: 1.0
      map/pts: 10.0
      motion/cls: 0.2
      motion/reg: 0.2
      plan/cls: 2.0
      plan/reg: 1.0
  seed: ${seed}
  backbone_lr_mult: 0.5
  optimizer:
    _target_: torch.optim.AdamW
    _partial_: true
    lr: 0.0004
    weight_decay: 0.001
  scheduler:
    _target_: united.systems.schedules.warmup_cosine
    _partial_: true
    warmup_steps: 500
  _target_: united.systems.NavsimSystem
  pdm_version: v1
  score_workers: 1
callbacks:
  model_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: epoch_{epoch:03d}
    monitor: ${optimized_metric}
    mode: max
    save_last: false
    save_top_k: 1
    auto_insert_metric_name: false
  last_checkpoint:
    _target_: united.utils.callbacks.LastCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    every_n_train_steps: 100
  lr_monitor:
    _target_: lightning.pytorch.callbacks.LearningRateMonitor
    logging_interval: step
  progress_bar:
    _target_: lightning.pytorch.callbacks.TQDMProgressBar
    refresh_rate: 10
logger:
  csv:
    _target_: lightning.pytorch.loggers.csv_logs.CSVLogger
    save_dir: ${paths.output_dir}
    name: csv
    prefix: ''
trainer:
  _target_: lightning.pytorch.trainer.Trainer
  default_root_dir: ${paths.output_dir}
  min_epochs: 1
  max_epochs: 3
  accelerator: cpu
  devices: 1
  num_nodes: 1
  precision: 32-true
  check_val_every_n_epoch: 3
  num_sanity_val_steps: 0
  gradient_clip_val: 25.0
  log_every_n_steps: 10
  deterministic: true
  limit_train_batches: null
  limit_val_batches: null
  limit_test_batches: null
  enable_progress_bar: true
  enable_model_summary: true
paths:
  root_dir: ${oc.env:UNITED_ROOT,${hydra:runtime.cwd}}
  data_dir: ${paths.root_dir}/data
  log_dir: ${paths.root_dir}/logs
  output_dir: ${hydra:runtime.output_dir}
ablation:
  split: test
  name: 'Table 4: paradigms and task components'
  key: paradigm
  paper:
    t4_id0:
      nc: 97.8
      dac: 91.9
      ep: 79.2
      ttc: 92.8
      comfort: 100.0
      pdms: 84.1
    t4_id1:
      nc: 97.6
      dac: 96.0
      ep: 80.4
      ttc: 93.1
      comfort: 100.0
      pdms: 86.7
    t4_id2:
      nc: 98.8
      dac: 96.7
      ep: 81.1
      ttc: 96.3
      comfort: 99.9
      pdms: 88.5
    t4_id3:
      nc: 98.8
      dac: 97.0
      ep: 82.7
      ttc: 96.7
      comfort: 99.9
      pdms: 89.5
    unitd:
      nc: 99.0
      dac: 97.2
      ep: 84.1
      ttc: 96.6
      comfort: 100.0
      pdms: 90.2
