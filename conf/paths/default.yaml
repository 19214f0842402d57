# Where things go. DRIVELAB_ROOT overrides the project root (default: the directory you run from).
defaults:  # the typed schema (drivelab.config.schema): a wrong type fails before any work
  - /drivelab_schema/paths@_here_
  - _self_
root_dir: ${oc.env:DRIVELAB_ROOT,${hydra:runtime.cwd}}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs
output_dir: ${hydra:runtime.output_dir}
