# python -m united.anchors data=<dataset> [anchors=<preset>]: k-means anchors over the training split's ground truth
defaults:
  - _self_
  - data: synthetic
  - anchors: synthetic
  - paths: default
  - hydra: default

task_name: anchors
seed: 0
split: train
out_dir: ${paths.root_dir}/data/anchors/${anchors.name}
counts: ${anchors.counts}
# the count in each file's name lets conf/anchors/*.yaml find the anchors of anchors.counts.* (cached per count)
file_name: "{kind}_{count}.npy"
