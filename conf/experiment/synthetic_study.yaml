# @package _global_
# The base run of the paper's ablations on the synthetic world (conf/ablation/*.yaml sweep it with seeds): the CPU
# default itself (conf/model/net/cpu.yaml at 64x128 on the 120-scene world, 3 epochs = 396 steps of batch 8, a fixed
# step budget, ~18 min on the 2 cores). Its perception does not learn within that budget (docs/experiments.md,
# "plan/cls 2.0 at three seeds": val PDMS 0.760 ± 0.022, det / map mAP 0.002 / 0.042), so the ablations here
# measure planning; a study world where perception learns in 15 minutes is still open. The tables recorded in
# docs/experiments.md ran at the paper's plan/cls 0.5: add 'model.net.loss_weights={plan/cls:0.5}' to rerun them.
#   python -m united.train +experiment=synthetic_study
tags: [synthetic, study]
