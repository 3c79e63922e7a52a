defaults:
  - default
accelerator: gpu
devices: 1
# bf16 autocast: fp32's exponent range, so no loss scaling (the paper is silent; Ampere and newer have bf16)
precision: bf16-mixed
# off on CUDA: deterministic kernels cost speed there, and some backward passes have none (PyTorch raises then)
deterministic: false
