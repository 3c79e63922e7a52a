# k-means anchors of nuscenes at the paper's counts (python -m united.anchors data=nuscenes anchors=nuscenes)
name: nuscenes
counts: {agent: 900, map: 100, plan: 24, path: 12, traj: 12}
files:
  agent: ${paths.data_dir}/anchors/${anchors.name}/agent_${anchors.counts.agent}.npy
  map: ${paths.data_dir}/anchors/${anchors.name}/map_${anchors.counts.map}.npy
  plan: ${paths.data_dir}/anchors/${anchors.name}/plan_${anchors.counts.plan}.npy
