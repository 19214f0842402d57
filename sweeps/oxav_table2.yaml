# Open X-AV Table 2: planning decoders and proposal ensembling (docs/results-oxav.md).
# Rows: LTF, DiffusionLTF, DiffusionLTF + ensembling N = 1, 2, 5, 10 (blended with the shared
# LTF head, Sec. 3.1: one checkpoint, evaluated once per N: eval.variants), logged trajectories.
# Columns: FDE and the trust-region score (open loop, the val split's rater frames), DS / SR in
# the closed loop (standing in for the paper's test server). Each job trains, then scores.
#   make oxav-table2 SCALE=small     # = collect, raters, references, the sweep, the report
#   python -m drivelab.pipeline --config-dir sweeps --config-name oxav_table2 scale=small
#   python -m drivelab.report sweeps/oxav_table2.yaml --scale small
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - _self_

task_name: oxav_table2
eval:
  openloop: true
  # inference variants of the same checkpoint (planner set_inference), each scored like the
  # model; a planner without them (ltf) ignores the list (drivelab.commands.pipeline)
  variants:
    n1: {proposals: 1, ltf_blend: 0.5}
    n2: {proposals: 2, ltf_blend: 0.5}
    n5: {proposals: 5, ltf_blend: 0.5}
    n10: {proposals: 10, ltf_blend: 0.5}

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}
  sweeper:
    params:
      experiment: oxav/diffusion_ltf,oxav/ltf
      seed: 0,1,2

report:
  runs: outputs/sweeps/oxav_table2-{scale}
  command: make oxav-table2 SCALE={scale}
  tables:
    table2:
      kind: ablation
      title: "Open X-AV Table 2: planning decoder and proposal ensembling (FDE m, trust-region score; closed-loop DS, SR %; mean, std, 95% CI over seeds)"
      digits: 2   # FDE and the trust-region score move in the second decimal
      out: results/oxav_table2
      label_columns: [method]
      metrics:
        - {column: fde, path: openloop.overall.fde}
        - {column: tr, path: openloop.trust_region.overall.score}
      reference: {experiment: oxav/diffusion_ltf, variant: n10}
      bootstrap: {resamples: 10000, seed: 0}
      # the contrasts pair these columns by training seed too (the doc quotes their intervals)
      contrast_metrics: [fde, tr]
      rows:
        - {experiment: oxav/ltf, method: LTF, label: LTF, paper: {fde: 5.77, rfs: 7.91}}
        - {experiment: oxav/diffusion_ltf, method: DiffusionLTF, label: DiffusionLTF, paper: {fde: 5.80, rfs: 7.88}}
        - {experiment: oxav/diffusion_ltf, variant: n1, method: "ensembling N=1", label: "N=1", paper: {fde: 5.65, rfs: 7.95}}
        - {experiment: oxav/diffusion_ltf, variant: n2, method: "ensembling N=2", label: "N=2", paper: {fde: 5.65, rfs: 7.96}}
        - {experiment: oxav/diffusion_ltf, variant: n5, method: "ensembling N=5", label: "N=5", paper: {fde: 5.63, rfs: 7.97}}
        - {experiment: oxav/diffusion_ltf, variant: n10, method: "ensembling N=10", label: "N=10", paper: {fde: 5.63, rfs: 7.97}}
      contrasts:
        - {label: "DiffusionLTF − LTF", a: {experiment: oxav/diffusion_ltf}, b: {experiment: oxav/ltf}}
        - {label: "N=10 − DiffusionLTF", a: {experiment: oxav/diffusion_ltf, variant: n10}, b: {experiment: oxav/diffusion_ltf}}
        - {label: "N=10 − N=1", a: {experiment: oxav/diffusion_ltf, variant: n10}, b: {experiment: oxav/diffusion_ltf, variant: n1}}
