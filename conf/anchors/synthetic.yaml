# k-means anchors of the synthetic world at the CPU preset's counts (python -m united.anchors anchors=synthetic)
name: synthetic
counts: {agent: 48, map: 24, plan: 16, path: 8, traj: 8}
# each file carries its count: anchors.counts.plan=8 needs plan_8.npy (`python -m united.anchors
# anchors.counts.plan=8` builds it beside the others) and is refused, naming the counts there, until it exists
files:
  agent: ${paths.data_dir}/anchors/${anchors.name}/agent_${anchors.counts.agent}.npy
  map: ${paths.data_dir}/anchors/${anchors.name}/map_${anchors.counts.map}.npy
  plan: ${paths.data_dir}/anchors/${anchors.name}/plan_${anchors.counts.plan}.npy
