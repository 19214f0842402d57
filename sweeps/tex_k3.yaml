# TEX-Drive Fig. 3, second curve: K3 swept with K2 = 3 (the full model, 3 seeds), into the run
# folder of tex_k2k3.yaml, whose report section draws both curves (make sweep-k2k3).
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_k3 scale=small
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - optional budget/tex_k2k3: ${scale}  # its per-scale budget (sweeps/budget/tex_k2k3/)
  - override experiment: tex_drive
  - _self_

task_name: tex_k2k3

hydra:
  sweep:
    subdir: k2_${model.temporal.k2}-k3_${model.planner.top_k}/seed_${seed}  # one folder per swept point (no "=": paths stay valid override values)
  sweeper:
    params:
      model.planner.top_k: 1,3,4,8   # K3 = 2 is tex_k2k3's K2 = 3 job
      seed: 0,1,2
