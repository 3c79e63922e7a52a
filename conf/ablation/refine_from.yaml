# @package _global_
# What the first decoder block refines: the clean anchor (prior + delta) or the noisy sample x_t (DiffusionDrive),
# >= 2 seeds each (the paper does not say; this sweep chooses the default):
#   python -m united.train -m +experiment=synthetic_study ablation=refine_from
ablation:
  split: test  # the best-by-val checkpoint's test metrics (train.test=true)
  name: "refine_from: anchor vs sample"
  key: model.net.refine_from
  paper: {}
hydra:
  sweeper:
    params:
      model.net.refine_from: anchor,sample
      seed: 0,1
