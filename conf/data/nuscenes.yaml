# nuScenes through nuscenes-devkit (see data/README.md); test = val (the official test split has no labels).
defaults:
  - synthetic
  - _self_
prepare: null
source:
  _target_: united.data.nuscenes.NuScenesSource
  _partial_: true
  root: ${oc.env:NUSCENES_ROOT,${paths.data_dir}/nuscenes}
  version: v1.0-trainval
  bev_range: ${data.bev_range}
splits: {train: train, val: val, test: val}
