# NAVSIM / OpenScene logs (see data/README.md): navtrain-style training on trainval logs, navtest on test logs.
defaults:
  - synthetic
  - _self_
prepare: null
source:
  _target_: united.data.navsim.NavsimSource
  _partial_: true
  root: ${oc.env:OPENSCENE_DATA_ROOT,${paths.data_dir}/navsim}
  future_frames: ${data.n_future}
  split_logs: {train: trainval, test: test}
  split_tokens: {}
  maps_root: ${oc.env:NUPLAN_MAPS_ROOT,null}
  bev_range: ${data.bev_range}
splits: {train: train, val: test, test: test}
n_hist: 3
n_future: 8
