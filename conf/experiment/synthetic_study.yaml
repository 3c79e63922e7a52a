# @package _global_
# The study preset of the paper's ablations on the synthetic world (conf/ablation/*.yaml sweep it with seeds):
# the CPU default (conf/model/net/cpu.yaml at 64x128 on the 120-scene world, 3 epochs = 396 steps of batch 8, a fixed
# step budget) with the deltas below.
#   python -m united.train +experiment=synthetic_study
tags: [synthetic, study]
