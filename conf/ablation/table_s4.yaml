# @package _global_
# Table S4 (the planning task's ARS threshold tau), inference only, on the same checkpoints:
#   python -m united.eval -m +experiment=synthetic_study ablation=table_s4 ckpt_path=A,B,C
# (A, B, C: each seed's best checkpoint, RUN/checkpoints/epoch_*.ckpt, the one its training run tested)
split: test
ablation:
  split: ${split}
  name: "Table S4: planning ARS threshold tau"
  key: ars.planning
  paper:  # NAVSIM v1 navtest PDMS, percent
    "0": {pdms: 88.23}
    "0.2": {pdms: 89.72}
    "0.3": {pdms: 90.23}
    "0.5": {pdms: 89.89}
hydra:
  sweeper:
    params:
      ars.planning: 0,0.2,0.3,0.5
