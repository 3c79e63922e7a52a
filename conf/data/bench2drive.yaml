# Bench2Drive clips (see data/README.md); split_file is a Bench2DriveZoo split JSON with train / val.
defaults:
  - synthetic
  - _self_
prepare: null
source:
  _target_: united.data.bench2drive.Bench2DriveSource
  _partial_: true
  root: ${oc.env:BENCH2DRIVE_ROOT,${paths.data_dir}/bench2drive}
  split_file: ${data.source.root}/splits.json
  maps_root: ${oc.env:BENCH2DRIVE_MAPS_ROOT,null}
  bev_range: ${data.bev_range}
splits: {train: train, val: val, test: val}
