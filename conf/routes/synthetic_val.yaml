# Closed-loop routes on the validation scenes of the synthetic world (the scenes the default model never
# trained on): one route per scene, from where the recorded scene starts along the ego's corridor.
# scenes / seed: the generated world (conf/data/synthetic.yaml data.prepare); split: val | test | train
scenes: 120
seed: 0
split: val
# number of routes (the first n scenes of the split; null: all 12)
n: null
# route length (m), at most the corridor ahead minus a margin
length: 200.0
# RouteTimeoutBehavior.MIN_TIMEOUT (s); the limit grows per metre advanced at 10 % of the speed limit
min_timeout: 300.0
