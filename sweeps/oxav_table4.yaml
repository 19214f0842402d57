# Open X-AV Table 4, post-training mixture: one pre-training on every source, then post-training on the
# target with the chosen auxiliary sources continuing their heads (>= 30% target rows per batch).
# Open-loop only, as the paper (FDE, the trust-region score on the target's val split).
#   make oxav-table4 SCALE=small    # = collect the sources, raters, the sweep, the report
#   python -m drivelab.pipeline --config-dir sweeps --config-name oxav_table4 scale=small
#   python -m drivelab.report sweeps/oxav_table4.yaml --scale small
# Shared pre-trainings are cached under outputs/stages/ (drivelab.commands.stages): Tables 3 and 4 share
# the all-sources one; a re-run skips finished stages and jobs, a killed stage resumes.
# Sources (synth ~ CARLA, plan ~ NAVSIM, percep ~ WOD-P, target ~ WOD-E2E): docs/multi-source.md.
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - override experiment: oxav/mixture
  - _self_

task_name: oxav_table4
oxav:
  pretrain: all

hydra:
  sweep:
    subdir: ${oxav.post}/seed_${seed}
  sweeper:
    params:
      # seeds vary slowest: the first jobs train the distinct pre-trainings side by side, the
      # later seeds find them done (a job whose pre-training another job is training waits)
      seed: 0,1,2
      oxav.post: none,synth,plan,percep,synth_plan,synth_percep,plan_percep,all

report:
  runs: outputs/sweeps/oxav_table4-{scale}
  command: make oxav-table4 SCALE={scale}
  tables:
    table4:
      kind: ablation
      closed_loop: false
      title: "Open X-AV Table 4: which auxiliary sources continue in post-training (pre-trained on all; FDE m, trust-region score; mean, std, 95% CI over 3 post-training seeds)"
      digits: 2   # FDE and the trust-region score move in the second decimal
      out: results/oxav_table4
      label_columns: [synth, plan, percep]
      metrics:
        - {column: fde, path: openloop.overall.fde}
        - {column: tr, path: openloop.trust_region.overall.score}
      # paired by post-training seed (same pre-training, same seed's data order per row)
      contrasts:
        - {label: "synth − none", a: {select: {oxav.post: synth}}, b: {select: {oxav.post: none}}}
        - {label: "plan − none", a: {select: {oxav.post: plan}}, b: {select: {oxav.post: none}}}
        - {label: "percep − none", a: {select: {oxav.post: percep}}, b: {select: {oxav.post: none}}}
        - {label: "synth_plan − none", a: {select: {oxav.post: synth_plan}}, b: {select: {oxav.post: none}}}
        - {label: "synth_percep − none", a: {select: {oxav.post: synth_percep}}, b: {select: {oxav.post: none}}}
        - {label: "plan_percep − none", a: {select: {oxav.post: plan_percep}}, b: {select: {oxav.post: none}}}
        - {label: "all − none", a: {select: {oxav.post: all}}, b: {select: {oxav.post: none}}}
      rows:
        - {select: {oxav.post: none}, label: none, synth: "✗", plan: "✗", percep: "✗", paper: {fde: 5.73, fde_std: 0.21, rfs: 7.84, rfs_std: 0.01}}
        - {select: {oxav.post: synth}, label: synth, synth: "✓", plan: "✗", percep: "✗", paper: {fde: 6.25, fde_std: 0.19, rfs: 7.76, rfs_std: 0.12}}
        - {select: {oxav.post: plan}, label: plan, synth: "✗", plan: "✓", percep: "✗", paper: {fde: 6.17, fde_std: 0.05, rfs: 7.77, rfs_std: 0.04}}
        - {select: {oxav.post: percep}, label: percep, synth: "✗", plan: "✗", percep: "✓", paper: {fde: 5.82, fde_std: 0.21, rfs: 7.83, rfs_std: 0.03}}
        - {select: {oxav.post: synth_plan}, label: synth_plan, synth: "✓", plan: "✓", percep: "✗", paper: {fde: 5.91, fde_std: 0.2, rfs: 7.81, rfs_std: 0.07}}
        - {select: {oxav.post: synth_percep}, label: synth_percep, synth: "✓", plan: "✗", percep: "✓", paper: {fde: 5.65, fde_std: 0.18, rfs: 7.8, rfs_std: 0.05}}
        - {select: {oxav.post: plan_percep}, label: plan_percep, synth: "✗", plan: "✓", percep: "✓", paper: {fde: 5.88, fde_std: 0.1, rfs: 7.8, rfs_std: 0.04}}
        - {select: {oxav.post: all}, label: all, synth: "✓", plan: "✓", percep: "✓", paper: {fde: 5.74, fde_std: 0.08, rfs: 7.84, rfs_std: 0.07}}
