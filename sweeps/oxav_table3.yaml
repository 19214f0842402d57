# Open X-AV Table 3, pre-training mixture: every subset of the auxiliary sources in pre-training (one
# pre-training seed, shared), then post-training on the target alone (3 post-training seeds).
# Open-loop only, as the paper (FDE, the trust-region score on the target's val split).
#   make oxav-table3 SCALE=small    # = collect the sources, raters, the sweep, the report
#   python -m drivelab.pipeline --config-dir sweeps --config-name oxav_table3 scale=small
#   python -m drivelab.report sweeps/oxav_table3.yaml --scale small
# Shared pre-trainings are cached under outputs/stages/ (drivelab.commands.stages): Tables 3 and 4 share
# the all-sources one; a re-run skips finished stages and jobs, a killed stage resumes.
# Sources (synth ~ CARLA, plan ~ NAVSIM, percep ~ WOD-P, target ~ WOD-E2E): docs/multi-source.md.
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - override experiment: oxav/mixture
  - _self_

task_name: oxav_table3
oxav:
  post: none

hydra:
  sweep:
    subdir: ${oxav.pretrain}/seed_${seed}
  sweeper:
    params:
      # seeds vary slowest: the first jobs train the distinct pre-trainings side by side, the
      # later seeds find them done (a job whose pre-training another job is training waits)
      seed: 0,1,2
      oxav.pretrain: none,synth,plan,percep,synth_plan,synth_percep,plan_percep,all

report:
  runs: outputs/sweeps/oxav_table3-{scale}
  command: make oxav-table3 SCALE={scale}
  tables:
    table3:
      kind: ablation
      closed_loop: false
      title: "Open X-AV Table 3: impact of pre-training with diverse data (post-training on the target; FDE m, trust-region score; mean, std, 95% CI over 3 post-training seeds)"
      digits: 2   # FDE and the trust-region score move in the second decimal
      out: results/oxav_table3
      label_columns: [synth, plan, percep]
      metrics:
        - {column: fde, path: openloop.overall.fde}
        - {column: tr, path: openloop.trust_region.overall.score}
      rows:
        - {select: {oxav.pretrain: none}, label: none, synth: "✗", plan: "✗", percep: "✗", paper: {fde: 6.33, fde_std: 0.46, rfs: 7.52, rfs_std: 0.01}}
        - {select: {oxav.pretrain: synth}, label: synth, synth: "✓", plan: "✗", percep: "✗", paper: {fde: 6.02, fde_std: 0.14, rfs: 7.75, rfs_std: 0.02}}
        - {select: {oxav.pretrain: plan}, label: plan, synth: "✗", plan: "✓", percep: "✗", paper: {fde: 5.94, fde_std: 0.16, rfs: 7.81, rfs_std: 0.03}}
        - {select: {oxav.pretrain: percep}, label: percep, synth: "✗", plan: "✗", percep: "✓", paper: {fde: 5.82, fde_std: 0.1, rfs: 7.85, rfs_std: 0.04}}
        - {select: {oxav.pretrain: synth_plan}, label: synth_plan, synth: "✓", plan: "✓", percep: "✗", paper: {fde: 5.74, fde_std: 0.17, rfs: 7.83, rfs_std: 0.04}}
        - {select: {oxav.pretrain: synth_percep}, label: synth_percep, synth: "✓", plan: "✗", percep: "✓", paper: {fde: 5.84, fde_std: 0.2, rfs: 7.74, rfs_std: 0.03}}
        - {select: {oxav.pretrain: plan_percep}, label: plan_percep, synth: "✗", plan: "✓", percep: "✓", paper: {fde: 5.9, fde_std: 0.09, rfs: 7.81, rfs_std: 0.04}}
        - {select: {oxav.pretrain: all}, label: all, synth: "✓", plan: "✓", percep: "✓", paper: {fde: 5.73, fde_std: 0.21, rfs: 7.84, rfs_std: 0.01}}
