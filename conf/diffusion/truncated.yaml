# Unified truncated diffusion (Eq. 1): train t ~ U{0, ..., train_trunc - 1} (Eq. 1's [1, T_trunc] as 0-based
# levels, as DiffusionDrive); inference from infer_start through a DDIM timestep list of `inference_steps`
# entries over `total_steps` (paper: T=20, 2 steps, m=10 -> [10, 0]).
_target_: united.model.diffusion.TruncatedDiffusion
num_train_timesteps: 1000
beta_schedule: scaled_linear
beta_start: 1.0e-4
beta_end: 2.0e-2
train_trunc: 50
infer_start: 8
inference_steps: 2
total_steps: 20
