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
  # decoded straight at the model input (DCT-scaled JPEG decoding, intrinsics rescaled to match)
  image_hw: ${data.image_hw}
  # images kept per worker: streaming rows hit when it holds batch x (n_hist + 1) x 6 views and
  # num_workers <= n_hist (each worker then sees a row's next clip)
  image_cache: 256
  decode_device: cpu  # cuda: nvJPEG decoding (needs data.num_workers=0)
splits: {train: train, val: val, test: val}
