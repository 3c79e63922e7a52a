# @package _global_
# Table 6 (Anchor Refresh Strategy), inference only: the same checkpoints evaluated with ARS off and on
#   python -m united.eval -m +experiment=synthetic_study ablation=table6 ckpt_path=A,B,C
# (A, B, C: each seed's best checkpoint, RUN/checkpoints/epoch_*.ckpt, the one its training run tested)
split: test
ablation:
  split: ${split}
  name: "Table 6: Anchor Refresh Strategy"
  key: ars.enabled
  paper:  # NAVSIM v1 navtest, percent
    "false": {nc: 98.4, dac: 96.8, ep: 81.7, ttc: 95.2, comfort: 99.9, pdms: 88.2}
    "true": {nc: 99.0, dac: 97.2, ep: 84.1, ttc: 96.6, comfort: 100.0, pdms: 90.2}
hydra:
  sweeper:
    params:
      ars.enabled: false,true
