# TEX-Drive Table 3 variants of the full model (KTP + E-MoE): what moves E-MoE's routing entropy
# and persistence (docs/results.md). Into the Table 4 run folder, whose report section lists them.
#   make routing SCALE=small         # = the two commands below (after make ablation)
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_table3 scale=small
#   python -m drivelab.report sweeps/tex_table4.yaml --scale small
# Re-runnable: finished jobs are skipped, killed ones resume from last.ckpt. On a cluster add
# hydra/launcher=slurm (or ray_cluster: docs/scaling.md); seed=... for more seeds.
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - _self_

task_name: tex_table4

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}  # one folder per swept point (no "=": paths stay valid override values)
  sweeper:
    params:
      experiment: >-
        tex_table3/emoe_tau05,tex_table3/emoe_balance,tex_table3/emoe_mu001,tex_table3/emoe_restart
      seed: 0,1,2
