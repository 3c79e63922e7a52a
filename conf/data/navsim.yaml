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
  # decoded straight at the model input (DCT-scaled JPEG decoding, intrinsics rescaled to match)
  image_hw: ${data.image_hw}
  image_cache: 32  # one clip of 4 x 8 images: consecutive NAVSIM windows (same batch) share 3 frames
  decode_device: cpu  # cuda: nvJPEG decoding (needs data.num_workers=0)
splits: {train: train, val: test, test: test}
n_hist: 3
n_future: 8
