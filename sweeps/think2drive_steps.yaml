# Think2Drive at equal experience (issue 25; docs/results-think2drive.md): Tab. 1's Dreamer
# against model-free SAC, but each job trains for a number of ENVIRONMENT STEPS, with the
# wall-clock budget off, so the two learners are compared at the same experience (the paper's
# sample-efficiency argument) where sweeps/think2drive.yaml compares them at the same 30
# minutes. The two experiments x 3 seeds x 3 env-step budgets, the same ones for both; each
# job trains, then drives its policy through the evaluator exactly as Tab. 1's jobs do (the
# same scenarios, episodes and evaluation seeds: rows pair), then the report.
#   make dreamer-steps SCALE=small   # the references, the 18 jobs one at a time, the report, the figure
#   python -m drivelab.rl --config-dir sweeps --config-name think2drive_steps scale=small hydra.launcher.n_jobs=1
#   python -m drivelab.report sweeps/think2drive_steps.yaml --scale small
#   python -m drivelab_dreamer.figures steps --table results/think2drive/steps.csv --out results/think2drive/steps.png
# The budgets depend on the scale: sweeps/budget/think2drive_steps/<scale>.yaml holds the
# largest, `steps_max` (smoke: 240; small: 20k; paper: 500k), and the sweep runs over a
# fraction of it, `steps_fraction` (0.25, 0.5, 1.0: small 5k, 10k, 20k), resolved with
# drivelab_calc into rl.env_steps. The fraction, not the env steps, is what the jobs record as
# their override, so the report's rows (selections of result.json overrides) are the same at
# every scale; their env_steps column says what each point is. A job's folder is named after
# its env steps. Fractions on the command line are written as here (1.0, not 1): the rows
# select the override's text.
# Cost at small (one job at a time, each using both cores; Tab. 1's rates: the Dreamer ~10.8
# env steps/s, SAC ~78): the Dreamer's 9 jobs collect 105k env steps, ~2.7 h; SAC's 9 ~23 min;
# 18 evaluations of 100 episodes (and 5 GIFs) ~20-30 min: ~3.5 hours on 2 cores (~7 core-hours).
# Re-runnable: a finished job is skipped, a killed one resumes from last.ckpt and its replay.
defaults:
  - rl
  - base/study  # what the studies share (sweeps/base/study.yaml)
  - budget/think2drive_steps: ${scale}  # steps_max per scale (sweeps/budget/think2drive_steps/)
  - _self_

task_name: think2drive_steps
steps_fraction: 1.0  # swept (0.25, 0.5, 1.0): this job's share of steps_max
rl:
  env_steps: ${drivelab_calc:'${steps_max} * ${steps_fraction}'}  # not the experiments' dreamer.env_steps
  time_budget_s: null  # off (null; 0 would end the run at its first step): env steps alone end it
eval:  # as sweeps/think2drive.yaml (Tab. 1): the same settings, the same episodes
  episodes_per_scenario: ${dreamer.episodes}
  gifs_per_scenario: 1

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/steps_${rl.env_steps}/seed_${seed}
  sweeper:
    params:
      experiment: think2drive/dreamer,think2drive/sac
      steps_fraction: 0.25,0.5,1.0
      seed: 0,1,2

# Read by `python -m drivelab.report` only (the jobs ignore it).
# Three ablation-kind tables: `kind: curve` reads no `metrics:` (per-scenario success, env
# steps) and plots against its swept override, here the scale-free fraction; the figure (DS
# against the measured env steps, one line per algorithm, the 95% t interval as a band) is
# drawn from steps.csv by `python -m drivelab_dreamer.figures steps` (make dreamer-steps).
report:
  runs: outputs/sweeps/think2drive_steps-{scale}
  command: make dreamer-steps SCALE={scale}
  tables:
    dreamer_steps:  # the Dreamer's curve: DS, SR, per-scenario success against env steps
      kind: ablation
      title: "Think2Drive's Dreamer against env steps (wall clock off): per-scenario success (%), DS, SR, the weighted DS (Eq. 7) and the env steps each job collected; mean, std and 95% CI over 3 seeds; ΔDS: the largest budget minus each smaller one, paired on seeds and episodes"
      out: results/think2drive
      file: dreamer_steps
      digits: 1
      label_columns: [algorithm, fraction]
      reference: {select: {experiment: think2drive/dreamer, steps_fraction: 1.0}}
      metrics: &steps_metrics
        - {column: env_steps, path: train.env_steps}
        - {column: main_road_merge, path: per_scenario.main_road_merge.success_rate, scale: 100.0}
        - {column: overtake, path: per_scenario.overtake.success_rate, scale: 100.0}
        - {column: hard_brake, path: per_scenario.hard_brake.success_rate, scale: 100.0}
        - {column: cut_in, path: per_scenario.cut_in.success_rate, scale: 100.0}
        - {column: speed_limit, path: per_scenario.speed_limit.success_rate, scale: 100.0}
        - {column: wds, path: overall.weighted_driving_score}
        - {column: updates, path: train.updates}
        - {column: train_seconds, path: train.train_seconds}
      rows:
        - {select: {experiment: think2drive/dreamer, steps_fraction: 0.25}, algorithm: Dreamer, fraction: 0.25}
        - {select: {experiment: think2drive/dreamer, steps_fraction: 0.5}, algorithm: Dreamer, fraction: 0.5}
        - {select: {experiment: think2drive/dreamer, steps_fraction: 1.0}, algorithm: Dreamer, fraction: 1.0}
    sac_steps:  # model-free SAC's curve, the same columns
      kind: ablation
      title: "Model-free SAC (Tab. 1's Roach row) against env steps (wall clock off): per-scenario success (%), DS, SR, the weighted DS (Eq. 7) and the env steps each job collected; mean, std and 95% CI over 3 seeds; ΔDS: the largest budget minus each smaller one, paired on seeds and episodes"
      out: results/think2drive
      file: sac_steps
      digits: 1
      label_columns: [algorithm, fraction]
      reference: {select: {experiment: think2drive/sac, steps_fraction: 1.0}}
      metrics: *steps_metrics
      rows:
        - {select: {experiment: think2drive/sac, steps_fraction: 0.25}, algorithm: SAC, fraction: 0.25}
        - {select: {experiment: think2drive/sac, steps_fraction: 0.5}, algorithm: SAC, fraction: 0.5}
        - {select: {experiment: think2drive/sac, steps_fraction: 1.0}, algorithm: SAC, fraction: 1.0}
    steps:  # both at each budget, and Dreamer − SAC paired at each (steps_contrasts.csv)
      kind: ablation
      title: "Think2Drive at equal env steps: Dreamer and model-free SAC at each budget (wall clock off); mean, std and 95% CI over 3 seeds; the contrasts: Dreamer − SAC at the same env steps, paired by training seed and evaluation episode (DS) and by seed (the other columns; env_steps: 0 by construction)"
      out: results/think2drive
      file: steps
      digits: 1
      label_columns: [algorithm, fraction]
      metrics: *steps_metrics
      rows:
        - {select: {experiment: think2drive/dreamer, steps_fraction: 0.25}, algorithm: Dreamer, fraction: 0.25}
        - {select: {experiment: think2drive/sac, steps_fraction: 0.25}, algorithm: SAC, fraction: 0.25}
        - {select: {experiment: think2drive/dreamer, steps_fraction: 0.5}, algorithm: Dreamer, fraction: 0.5}
        - {select: {experiment: think2drive/sac, steps_fraction: 0.5}, algorithm: SAC, fraction: 0.5}
        - {select: {experiment: think2drive/dreamer, steps_fraction: 1.0}, algorithm: Dreamer, fraction: 1.0}
        - {select: {experiment: think2drive/sac, steps_fraction: 1.0}, algorithm: SAC, fraction: 1.0}
      # a side selects by `select:` (a bare key other than `experiment` would be ignored);
      # labels without step counts: the same at every scale (the claims ledger's rows)
      contrasts:
        - {label: "Dreamer − SAC, a quarter of the budget", a: {select: {experiment: think2drive/dreamer, steps_fraction: 0.25}}, b: {select: {experiment: think2drive/sac, steps_fraction: 0.25}}}
        - {label: "Dreamer − SAC, half the budget", a: {select: {experiment: think2drive/dreamer, steps_fraction: 0.5}}, b: {select: {experiment: think2drive/sac, steps_fraction: 0.5}}}
        - {label: "Dreamer − SAC, the whole budget (Tab. 1's Dreamer experience at small)", a: {select: {experiment: think2drive/dreamer, steps_fraction: 1.0}}, b: {select: {experiment: think2drive/sac, steps_fraction: 1.0}}}
