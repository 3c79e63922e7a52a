# @package _global_
# Table 5 (memory queue and TTM in the unified paradigm), >= 2 seeds per row (ID 1 is Table 4's ID 2, one model):
#   python -m united.train -m +experiment=synthetic_study ablation=table5
# or, where Table 4 ran, only the rows it lacks (paradigm=t5_id0,t5_id2,t5_id3 seed=0,1), tabulated with Table 4's:
#   python -m united.utils.sweep_summary OUT TABLE4_SWEEP TABLE5_SWEEP --ablation table5
ablation:
  split: test  # the best-by-val checkpoint's test metrics (train.test=true)
  name: "Table 5: memory queue and TTM"
  key: paradigm
  paper:  # NAVSIM v1 navtest, percent
    t5_id0: {nc: 98.9, dac: 96.0, ep: 81.0, ttc: 96.4, comfort: 99.9, pdms: 88.2}
    t4_id2: {nc: 98.8, dac: 96.7, ep: 81.1, ttc: 96.3, comfort: 99.9, pdms: 88.5}
    t5_id2: {nc: 98.8, dac: 96.8, ep: 82.2, ttc: 96.4, comfort: 99.9, pdms: 89.0}
    t5_id3: {nc: 99.0, dac: 97.1, ep: 82.5, ttc: 96.5, comfort: 99.9, pdms: 89.4}
    unitd: {nc: 99.0, dac: 97.2, ep: 84.1, ttc: 96.6, comfort: 100.0, pdms: 90.2}
hydra:
  sweeper:
    params:
      paradigm: t5_id0,t4_id2,t5_id2,t5_id3,unitd
      seed: 0,1
