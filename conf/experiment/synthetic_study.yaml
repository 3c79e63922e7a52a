# @package _global_
# The base run of the paper's ablations on the synthetic world (conf/ablation/*.yaml sweep it with seeds): the CPU
# default itself (conf/model/net/cpu.yaml at 64x128 on the 120-scene world, 3 epochs = 396 steps of batch 8, a fixed
# step budget, ~18 min on the 2 cores). Its perception does not learn within that budget (docs/experiments.md,
# "three seeds of the CPU default": val PDMS 0.733 ± 0.049, det / map mAP 0.003 / 0.034), so the ablations here
# measure planning; a study world where perception learns in 15 minutes is still open.
#   python -m united.train +experiment=synthetic_study
tags: [synthetic, study]
