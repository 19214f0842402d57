# BYOL-Drive Table 4 (component ablation) on the front camera: 4 rows x 3 seeds, each job =
# train + closed-loop evaluation (drivelab.commands.pipeline), one result.json per job; then a linear
# probe of each job's frozen state (probe.json) and Fig. 6 from the full model.
#   make byol-ablation SCALE=small     # = collection + references + the sweep + probes + report
#   python -m drivelab.pipeline --config-dir sweeps --config-name byol_table4 scale=small
#   python -m drivelab_byol.probe --runs outputs/sweeps/byol_table4-small --max-chunks 300
#   python -m drivelab.report sweeps/byol_table4.yaml --scale small
# At scale=small each job trains 51,200 windows (sweeps/budget/byol_table4/small.yaml).
# Re-runnable: finished jobs are skipped, killed ones resume from last.ckpt.
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - optional budget/byol_table4: ${scale}  # its per-scale budget (sweeps/budget/byol_table4/)
  - _self_

task_name: byol_table4

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}
  sweeper:
    params:
      experiment: byol_table4/base,byol_table4/bev,byol_table4/byol,byol_table4/full
      seed: 0,1,2

# Read by `python -m drivelab.report` only (the jobs ignore it).
report:
  runs: outputs/sweeps/byol_table4-{scale}
  command: make byol-ablation SCALE={scale}
  tables:
    table4:
      kind: ablation
      title: "BYOL-Drive Table 4: ablation on the front camera (DS, RC %, IS; mean, std, 95% CI over seeds; probe R² of the frozen state)"
      out: results/byol_table4
      digits: 2   # IS and the probes' R² live in [0, 1]
      label_columns: [bev, byol]
      reference: {experiment: byol_table4/full}
      bootstrap: {resamples: 10000, seed: 0}
      metrics:
        - {column: rc, path: overall.route_completion, scale: 100.0}
        - {column: is, path: overall.infraction_score}
        - {column: val_ade_cm, path: val.val/ade, scale: 100.0}
        # linear probe of the frozen state (drivelab_byol.probe): R² on val frames of the
        # leader's distance (all frames) and relative speed (frames with a leader)
        - {column: probe_distance_r2, path: targets.leader_distance.all.r2, file: probe.json}
        - {column: probe_rel_speed_r2, path: targets.leader_rel_speed.with_leader.r2, file: probe.json}
      rows:  # the paper's numbers: CARLA Town05 Long (DS, RC %, IS)
        - {experiment: byol_table4/base, label: Base, bev: "✗", byol: "✗", paper: {ds: 39.1, rc: 65.6, is: 0.53}}
        - {experiment: byol_table4/bev, label: "+BeV", bev: "✓", byol: "✗", paper: {ds: 55.6, rc: 83.2, is: 0.67}}
        - {experiment: byol_table4/byol, label: "+BYOL", bev: "✗", byol: "✓", paper: {ds: 41.6, rc: 67.6, is: 0.62}}
        - {experiment: byol_table4/full, label: "Full (BeV + BYOL)", bev: "✓", byol: "✓", paper: {ds: 68.6, rc: 96.5, is: 0.71}}
      # the paper's claims, one component against another with the rest fixed
      contrasts:
        - {label: "+BeV − Base", a: {experiment: byol_table4/bev}, b: {experiment: byol_table4/base}}
        - {label: "+BYOL − Base", a: {experiment: byol_table4/byol}, b: {experiment: byol_table4/base}}
        - {label: "Full − +BeV (BYOL beyond BEV supervision)", a: {experiment: byol_table4/full}, b: {experiment: byol_table4/bev}}
        - {label: "Full − +BYOL", a: {experiment: byol_table4/full}, b: {experiment: byol_table4/byol}}
