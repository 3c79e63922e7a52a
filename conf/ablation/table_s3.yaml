# @package _global_
# Table S3 (denoising steps), inference only, on the same checkpoints:
#   python -m united.eval -m +experiment=synthetic_study ablation=table_s3 ckpt_path=A,B,C
# (A, B, C: each seed's best checkpoint, RUN/checkpoints/epoch_*.ckpt, the one its training run tested)
split: test
ablation:
  split: ${split}
  name: "Table S3: denoising steps"
  key: diffusion.inference_steps
  paper:  # NAVSIM v1 navtest PDMS, percent
    "1": {pdms: 89.57}
    "2": {pdms: 90.23}
    "5": {pdms: 89.95}
hydra:
  sweeper:
    params:
      diffusion.inference_steps: 1,2,5
