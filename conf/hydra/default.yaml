defaults:
  - override help: drivelab  # --help: drivelab's header (conf/hydra/help/drivelab.yaml)

run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  # resolved before any job runs, when ${hydra:runtime.cwd} (paths.root_dir) is not set yet
  dir: ${oc.env:DRIVELAB_ROOT,.}/outputs/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
