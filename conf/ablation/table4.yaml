# @package _global_
# Table 4 (paradigms and task components), >= 3 seeds per row:
#   python -m united.train -m +experiment=synthetic_study ablation=table4
# summary_seeds.md in the sweep dir: mean ± std over seeds per row, the paper's NAVSIM v1 row beside it.
ablation:
  split: test  # the best-by-val checkpoint's test metrics (train.test=true)
  name: "Table 4: paradigms and task components"
  key: paradigm  # the swept option that names the paper's row
  paper:  # NAVSIM v1 navtest, percent
    t4_id0: {nc: 97.8, dac: 91.9, ep: 79.2, ttc: 92.8, comfort: 100.0, pdms: 84.1}
    t4_id1: {nc: 97.6, dac: 96.0, ep: 80.4, ttc: 93.1, comfort: 100.0, pdms: 86.7}
    t4_id2: {nc: 98.8, dac: 96.7, ep: 81.1, ttc: 96.3, comfort: 99.9, pdms: 88.5}
    t4_id3: {nc: 98.8, dac: 97.0, ep: 82.7, ttc: 96.7, comfort: 99.9, pdms: 89.5}
    unitd: {nc: 99.0, dac: 97.2, ep: 84.1, ttc: 96.6, comfort: 100.0, pdms: 90.2}
hydra:
  sweeper:
    params:
      paradigm: t4_id0,t4_id1,t4_id2,t4_id3,unitd
      seed: 0,1,2
