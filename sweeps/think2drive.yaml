# Think2Drive's Table 1 (Tab. 1: DS and weighted DS, Roach against Think2Drive) on drivelab's
# straight roads (Li et al. 2024, Sec. 4.4;
# docs/results-think2drive.md): the Dreamer planner against model-free SAC (the paper's Roach
# row: its model-free baseline with everything else the same), both trained for the same
# wall-clock budget (dreamer.time_budget_s: 30 minutes at small) on the five straight-road
# scenarios with Eq. 8's reward, x 3 seeds; each job trains, drives its policy through the
# evaluator (per-scenario success, DS, SR, the weighted DS of Eq. 7), then the report.
#   make dreamer-study SCALE=small
#   python -m drivelab.rl --config-dir sweeps --config-name think2drive scale=small hydra.launcher.n_jobs=1
#   python -m drivelab.report sweeps/think2drive.yaml --scale small
# One job at a time (the make target passes hydra.launcher.n_jobs=1: each job uses both
# cores, the learner and its 2 env workers, and a wall-clock budget needs them). Re-runnable:
# a finished job is skipped, a killed one resumes from last.ckpt and its replay.
defaults:
  - rl
  - base/study  # what the studies share (sweeps/base/study.yaml)
  - _self_

task_name: think2drive
eval:
  episodes_per_scenario: ${dreamer.episodes}
  gifs_per_scenario: 1   # the reference rows (constant velocity, the expert): make dreamer-study

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}
  sweeper:
    params:
      experiment: think2drive/dreamer,think2drive/sac
      seed: 0,1,2

# Read by `python -m drivelab.report` only (the jobs ignore it).
report:
  runs: outputs/sweeps/think2drive-{scale}
  command: make dreamer-study SCALE={scale}
  tables:
    table1:  # the paper's Tab. 1 (its Tab. 2 is CARLA's per-scenario success)
      kind: ablation
      title: "Think2Drive Table 1 on the straight roads: per-scenario success (%) of Dreamer and model-free SAC trained for the same wall-clock budget, DS, SR and the weighted DS (Eq. 7); mean, std and 95% CI over 3 seeds; paper_*: the paper's Table 1 rows (CARLA, not comparable in value)"
      out: results/think2drive
      file: table1
      digits: 1
      label_columns: [model]
      reference: {select: {experiment: think2drive/dreamer}}
      metrics:
        - {column: main_road_merge, path: per_scenario.main_road_merge.success_rate, scale: 100.0}
        - {column: overtake, path: per_scenario.overtake.success_rate, scale: 100.0}
        - {column: hard_brake, path: per_scenario.hard_brake.success_rate, scale: 100.0}
        - {column: cut_in, path: per_scenario.cut_in.success_rate, scale: 100.0}
        - {column: speed_limit, path: per_scenario.speed_limit.success_rate, scale: 100.0}
        - {column: wds, path: overall.weighted_driving_score}
        - {column: env_steps, path: train.env_steps}
      rows:
        - {select: {experiment: think2drive/dreamer}, model: "Think2Drive (Dreamer)", paper: {ds: 83.8, wds: 89.0}}
        - {select: {experiment: think2drive/sac}, model: "model-free SAC (the paper's Roach row: PPO)", paper: {ds: 57.5, wds: 54.8}}
