# The CPU-sized UniTeD network of the synthetic default and the tests: the paper's network (paper.yaml) with
# these sizes and one training delta.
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
