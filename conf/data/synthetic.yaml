# The synthetic multi-view driving world (generated on first use into data/synthetic/<rig>_<H>x<W>_n<scenes>_s<seed>).
_target_: united.data.datamodule.ClipDataModule
_convert_: all  # plain lists and dicts: checkpoints then load with weights_only=True
prepare:
  _target_: united.data.synthetic.ensure_synthetic
  _partial_: true
  root: ${data.source.root}
  scenes: 120  # 96 train / 12 val / 12 test scenes: 1056 training clips, 132 for validation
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
# history frames per clip (the paper experiments use 3; the CPU default 1 to fit 15 minutes)
n_hist: 1
n_future: 8
image_hw: [64, 128]  # the CPU size (the paper experiments: 352 x 640)
# image_hw must be a multiple of it: the backbone's coarsest feature stride (ResNet stage 4 of both presets)
image_stride: 32
# map GT range (x_min, x_max, y_min, y_max) in the ego frame, metres: 60 x 30 m as MapTR's roi
bev_range: [-30.0, 30.0, -15.0, 15.0]
perception_range: [-50.0, 50.0, -50.0, 50.0]
max_agents: 64
max_map: 64
augment: false
seed: ${seed}
# dataset split behind each role (two roles may share a split, e.g. nuScenes evaluates on val)
splits: {train: train, val: val, test: test}
# null: every bad frame is an error; true: bad frames are skipped, counted and logged
skip_bad_frames: null
