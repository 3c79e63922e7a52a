# The CPU-sized UniTeD network of the synthetic default and the tests: the paper's network (paper.yaml) with
# these sizes.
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
