# Bench2Drive anchors: agents, map, and the two planning groups (path every 1 m over 20 m, 6 x 0.5 s trajectory)
name: bench2drive
counts: {agent: 900, map: 100, plan: 24, path: 12, traj: 12}
files:
  agent: ${paths.data_dir}/anchors/${anchors.name}/agent_${anchors.counts.agent}.npy
  map: ${paths.data_dir}/anchors/${anchors.name}/map_${anchors.counts.map}.npy
  path: ${paths.data_dir}/anchors/${anchors.name}/path_${anchors.counts.path}.npy
  traj: ${paths.data_dir}/anchors/${anchors.name}/traj_${anchors.counts.traj}.npy
