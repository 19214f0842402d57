# TEX-Drive Fig. 3: K2 swept with K3 = 2 (this file), and K3 swept with K2 = 3 (tex_k3.yaml,
# same run folder); the full model, 3 seeds. The report section below draws both curves.
#   make sweep-k2k3 SCALE=small      # = both sweeps, then the report:
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_k2k3 scale=small
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_k3 scale=small
#   python -m drivelab.report sweeps/tex_k2k3.yaml --scale small
# The K2 = 3, K3 = 2 point is run once (here) and appears in both curves.
# At scale=small each point trains on half of Table 4's windows budget (38,400 windows:
# sweeps/budget/tex_k2k3/small.yaml, for tex_k3.yaml too): 27 jobs at the full budget take ~100 min.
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
      model.temporal.k2: 1,2,3,5,8
      seed: 0,1,2

report:
  runs: outputs/sweeps/tex_k2k3-{scale}
  command: make sweep-k2k3 SCALE={scale}
  tables:
    k2:
      kind: curve
      title: "TEX-Drive Fig. 3, K2 swept (K3 = 2)"
      out: results/tex_k2k3
      file: k2
      param: model.temporal.k2
      column: k2
      select: {experiment: tex_drive}
      reference: {value: 3}  # the full model's K2 = 3 (K3 = 2): paired DS differences
      bootstrap: {resamples: 10000, seed: 0}
    k3:
      kind: curve
      title: "TEX-Drive Fig. 3, K3 swept (K2 = 3)"
      out: results/tex_k2k3
      file: k3
      param: model.planner.top_k
      column: k3
      select: {experiment: tex_drive}
      baseline: {value: 2, select: {model.temporal.k2: 3}}  # the K2 sweep's K2 = 3 jobs
      reference: {value: 2}  # K3 = 2 (K2 = 3), the same jobs as K2 = 3 above
      bootstrap: {resamples: 10000, seed: 0}
  figure:
    out: results/tex_k2k3
    file: curves.png
    title: "TEX-Drive Fig. 3 at drivelab scale"
    xlabel: "K2 (key frames, K3 = 2) / K3 (active experts, K2 = 3)"
    curves: {k2: "K2 (K3 = 2)", k3: "K3 (K2 = 3)"}
