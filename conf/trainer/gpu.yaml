defaults:
  - default
accelerator: gpu
devices: 1
precision: 16-mixed
# off on CUDA: deterministic kernels cost speed there, and some backward passes have none (PyTorch raises then)
deterministic: false
