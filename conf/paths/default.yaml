# root_dir: the repository (the working directory Hydra was started from unless UNITED_ROOT is set)
root_dir: ${oc.env:UNITED_ROOT,${hydra:runtime.cwd}}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
