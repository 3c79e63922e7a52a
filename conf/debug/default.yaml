# @package _global_
# Debug runs: CPU, no workers, anomaly detection, output under logs/debug/.
task_name: debug
logger: null
callbacks: null
test: false
baselines: []
trainer:
  accelerator: cpu
  devices: 1
data:
  num_workers: 0
