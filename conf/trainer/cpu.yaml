defaults:
  - default
accelerator: cpu
devices: 1
# the CPU default: 2 epochs of the synthetic world (~9 minutes on 2 idle cores); the wall-time cap keeps
# `python -m united.train` (generation + training + evaluation + baselines) within 15 minutes on slower machines
max_epochs: 2
max_time: "00:00:11:00"
