# The CPU-sized UniTeD network of the synthetic default and the tests: the paper's network (paper.yaml) with
# these sizes and two training deltas.
defaults:
  - paper
  - _self_
dim: 64
num_blocks: 2
num_heads: 4
num_views: 6
num_levels: 3
memory_topk: {agent: 16, map: 8, plan: 4, path: 4, traj: 4}
decoder:
  ffn_ratio: 2.0
  num_freqs: 4
  num_learnable_pts: 2
# train half the samples on the t = 0 pass as inference feeds it (docs/experiments.md, "unrolled training"); the
# paper's preset keeps its objective (0)
unroll_prob: 0.5
# the planning score's focal loss at 2.0 instead of the paper's 0.5: at 396 steps the score head picks the stop or a
# far candidate otherwise (docs/experiments.md, "plan/cls 2.0 at three seeds"); the paper's preset keeps 0.5
loss_weights:
  plan/cls: 2.0
