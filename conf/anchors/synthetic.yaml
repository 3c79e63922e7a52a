# k-means anchors of the synthetic world at the CPU preset's counts (python -m united.anchors anchors=synthetic)
name: synthetic
counts: {agent: 48, map: 24, plan: 16, path: 8, traj6: 8}
files:
  agent: ${paths.data_dir}/anchors/${anchors.name}/agent.npy
  map: ${paths.data_dir}/anchors/${anchors.name}/map.npy
  plan: ${paths.data_dir}/anchors/${anchors.name}/plan.npy
