# The UniTeD network at the paper's size (Method / appendix: C = 256, L = 6, ResNet-34 FPN at 4 levels, 8 cameras);
# the one home of its sizes. cpu.yaml holds the CPU preset's deltas to it.
_target_: united.model.UniTeD
_convert_: all
anchors: ${anchors.files}
planning_flavour: trajectory
backbone: ${backbone}
diffusion: ${diffusion}
paradigm: ${paradigm}
memory: ${memory}
ars: ${ars}
dim: 256
num_blocks: 6
num_heads: 8
num_views: 8
num_levels: 4
image_hw: ${data.image_hw}
# queries per task carried to the next frames (at most the task's anchors): SparseDrive keeps 600 of its 900
# detection and 33 of its 100 map instances; 6 of the 24 planning candidates is our choice (the paper is silent)
memory_topk: {agent: 600, map: 33, plan: 6, path: 6, traj: 6}
decoder:
  ffn_ratio: 4.0
  # sine frequencies per anchor coordinate of the anchor embedding (DiffusionDrive)
  num_freqs: 8
  # motion: modes x waypoints at 0.5 s (SparseDrive's 6 modes over 6 s)
  motion_modes: 6
  motion_horizon: 12
  # keypoints (the paper is silent): learnable box points beside the 7 fixed ones (SparseDrive: 6); map points
  # lifted to 3 heights with one learned offset each; waypoints at 2 heights without offsets
  num_learnable_pts: 6
  map_offsets: 1
  map_heights: [-0.5, 0.0, 0.5]
  plan_heights: [0.0, 0.5]
  attn_dropout: 0.1
# the first decoder block refines each query's clean anchor (anchor) or the noisy x_t as DiffusionDrive (sample);
# the paper is silent: anchor, chosen by ablation=refine_from (docs/experiments.md, "three seeds of the CPU default")
refine_from: anchor
# the ego status (velocity, acceleration) the planning queries read: full (NAVSIM's agents) | velocity | none
ego_status: full
# the probability that a training clip's planning queries do not read the ego status (the ego-status shortcut;
# benchmarks/README.md "Closed loop"): 0 as NAVSIM's agents
ego_dropout: 0.0
# the fraction of training samples whose pass is a later pass of the inference schedule, fed by the earlier passes
# run without grad (UniTeD.unrolled); 0: every sample at a random level from the noisy anchors (DiffusionDrive)
unroll_prob: 0.0
# the min-max ranges of the diffusion spaces (AnchorNormalizer), ego frame (x forward, y left), metres; the paper
# gives none
normalizer:
  bev_range: [-50.0, 50.0, -50.0, 50.0]  # agent x, y: the 100 m BEV square around the ego (our choice)
  z_range: [-5.0, 5.0]  # agent z (our choice)
  size_range: [0.1, 20.0]  # agent w, l, h, diffused as their logs (our choice)
  vel_max: 20.0  # agent |vx|, |vy|, |vz| in m/s (our choice)
  map_range: [-30.0, 30.0, -15.0, 15.0]  # SparseDrive's 60 x 30 m map ROI (roi_size, sparsedrive_small_stage1.py)
  plan_range: [-1.2, 55.7, -20.0, 26.0]  # DiffusionDrive's norm_odo: the NAVSIM train-split extremes
  path_range: [-2.0, 22.0, -20.0, 20.0]  # the 20 m Bench2Drive path with margins (our choice)
# loss term -> weight (appendix "Training Objective"; SparseDrive's projects/configs/sparsedrive_small_stage2.py); a
# planning group without weights of its own takes those of plan/
loss_weights:
  det/cls: 2.0  # det_head loss_cls FocalLoss
  det/box: 0.25  # det_head loss_reg SparseBox3DLoss L1
  det/cns: 1.0  # det_head loss_reg centerness
  det/yns: 1.0  # det_head loss_reg yawness
  map/cls: 1.0  # map_head loss_cls FocalLoss
  map/pts: 10.0  # map_head loss_reg SparseLineLoss L1
  motion/cls: 0.2  # motion_plan_head motion_loss_cls
  motion/reg: 0.2  # motion_plan_head motion_loss_reg
  plan/cls: 0.5  # motion_plan_head plan_loss_cls
  plan/reg: 1.0  # motion_plan_head plan_loss_reg
