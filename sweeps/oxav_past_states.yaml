# Open X-AV Table 5, row 5 ("Add past states to status tokens", docs/results-oxav.md): the
# DiffusionLTF with past speeds and past positions as two more status tokens
# (model.planner.past_states=4: the 4 most recent 2 Hz past states, 2 s) against the same
# planner without them (0, as Tables 2-4 ran). Each job trains, drives every scenario and
# scores open loop (FDE, the trust-region score), 3 seeds.
#   make oxav-past-states SCALE=small   # = collect, raters, vocabulary, references, sweep, report
#   python -m drivelab.pipeline --config-dir sweeps --config-name oxav_past_states scale=small
#   python -m drivelab.report sweeps/oxav_past_states.yaml --scale small
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - _self_

task_name: oxav_past_states
eval:
  openloop: true

hydra:
  sweep:
    subdir: past_${model.planner.past_states}/seed_${seed}
  sweeper:
    params:
      experiment: oxav/diffusion_ltf
      model.planner.past_states: 0,4
      seed: 0,1,2

report:
  runs: outputs/sweeps/oxav_past_states-{scale}
  command: make oxav-past-states SCALE={scale}
  tables:
    past_states:
      kind: ablation
      title: "Open X-AV Table 5 row 5: past states as status tokens (FDE m, trust-region score; closed-loop DS, SR %; mean, std, 95% CI over seeds)"
      digits: 2
      out: results/oxav_past_states
      label_columns: [method]
      metrics:
        - {column: fde, path: openloop.overall.fde}
        - {column: tr, path: openloop.trust_region.overall.score}
      reference: {select: {model.planner.past_states: 0}}
      bootstrap: {resamples: 10000, seed: 0}
      # the paper's test-server RFS of submissions 4 (before) and 5 (past states added); its
      # submission 4 also trained on the validation split, so only the direction compares
      rows:
        - {select: {model.planner.past_states: 0}, method: "DiffusionLTF", label: "no past states", paper: {rfs: 7.49}}
        - {select: {model.planner.past_states: 4}, method: "DiffusionLTF + past states", label: "+ past states", paper: {rfs: 7.59}}
      contrasts:
        - {label: "+ past states − without", a: {select: {model.planner.past_states: 4}}, b: {select: {model.planner.past_states: 0}}}
