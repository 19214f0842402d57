# TEX-Drive Fig. 3, second curve: K3 swept with K2 = 3 (the full model, 3 seeds), into the run
# folder of tex_k2k3.yaml, whose report section draws both curves (make sweep-k2k3).
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_k3 scale=small
defaults:
  - train
  - override hydra/launcher: joblib
  - override experiment: tex_drive
  - _self_

task_name: tex_k2k3
torch_threads: 1
workers: 1
eval:
  references: false
  gifs_per_scenario: 0

hydra:
  mode: MULTIRUN
  sweep:
    dir: ${paths.log_dir}/sweeps/tex_k2k3-${scale_name}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [scale]
  launcher:
    n_jobs: ${drivelab_cpus:}
  sweeper:
    params:
      model.planner.top_k: 1,3,4,8   # K3 = 2 is tex_k2k3's K2 = 3 job
      seed: 0,1,2
