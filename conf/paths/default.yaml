# Where things go. DRIVELAB_ROOT overrides the project root (default: the directory you run from).
root_dir: ${oc.env:DRIVELAB_ROOT,${hydra:runtime.cwd}}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs
output_dir: ${hydra:runtime.output_dir}
