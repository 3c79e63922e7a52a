defaults:
  - default
accelerator: cpu
devices: 1
# the CPU default: 3 epochs of the synthetic world (~10 minutes of training on 2 idle cores, by the progress bars of
# a default run), validated once at the end (~40 s for the 132 val clips); the wall-time cap keeps
# `python -m united.train` (generation + training + evaluation + baselines) within 15 minutes on slower machines
# (a clean clone under load, with 11 minutes: 14 min 14 s), and train.py then validates right after the capped fit
max_epochs: 3
check_val_every_n_epoch: 3
max_time: "00:00:10:30"
