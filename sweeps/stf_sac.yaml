# STF-SAC's decision tables (Luo, Sun & Hong 2024, Sec. 3.2; docs/results-stf.md): SAC whose
# state adds the STF predictor's forecasts (ours), the EGCN and BiLSTM baselines' (EGCN-SAC,
# Bi-SAC), or none (a row the paper lacks), x the three settings (highway, intersection, the
# obstacle setups, one policy for the three setups) x 3 seeds; each job trains for a fixed
# env-step budget (rl.env_steps) and drives its policy through the evaluator, then the report.
#   make sac-study SCALE=small     # = make stf-predictor (skips finished jobs) + the sweep + the report
#   python -m drivelab.rl --config-dir sweeps --config-name stf_sac scale=small
#   python -m drivelab.report sweeps/stf_sac.yaml --scale small
# Re-runnable: a finished job (its result.json matches its config) is skipped, a killed one
# resumes from last.ckpt and its replay.
defaults:
  - rl
  - base/study  # what the studies share (sweeps/base/study.yaml)
  - _self_

task_name: stf_sac
workers: 1         # closed-loop episodes in the job's own process
rl:
  num_envs: 1          # one job per core: the env steps in the job's process,
  asynchronous: false  # no worker processes (they would compete with the other job)
  env_steps: ${sac_study.env_steps}            # conf/rl_scale/<scale>.yaml sac_study
  learning_starts: ${sac_study.learning_starts}
model:
  planner:
    hidden: ${sac_study.hidden}
eval:
  episodes_per_scenario: ${sac_study.episodes}  # small: 20 (rates in steps of 5 % per seed)
  gifs_per_scenario: 1

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.env}/${hydra:runtime.choices.experiment}/seed_${seed}
  sweeper:
    params:  # the rows without a predictor first: they need no `make stf-predictor` run
      experiment: stf_sac/none,stf_sac/bilstm,stf_sac/stf,stf_sac/egcn
      env: stf_highway,stf_intersection,stf_obstacles
      seed: 0,1,2

# Read by `python -m drivelab.report` only (the jobs ignore it).
report:
  runs: outputs/sweeps/stf_sac-{scale}
  command: make sac-study SCALE={scale}
  tables:
    highway:
      kind: ablation
      title: "STF-SAC highway table: the straight 5-lane highway: success, crash and overtime rates (%), average test reward and time (s), mean, std and 95% CI over seeds; paper_*: the paper's row"
      out: results/stf_sac
      file: highway
      digits: 2
      label_columns: [model]
      reference: {select: {experiment: stf_sac/stf, env: stf_highway}}
      metrics:
        - {column: success, path: per_scenario.stf_highway.success_rate, scale: 100.0}
        - {column: crash, path: per_scenario.stf_highway.crash_rate, scale: 100.0}
        - {column: overtime, path: per_scenario.stf_highway.overtime_rate, scale: 100.0}
        - {column: reward, path: per_scenario.stf_highway.avg_reward}
        - {column: time, path: per_scenario.stf_highway.avg_time}
      rows:
        - {select: {experiment: stf_sac/stf, env: stf_highway}, model: "STF-SAC (ours)", paper: {success: 100, crash: 0, overtime: 0, reward: 654.29, time: 5.54}}
        - {select: {experiment: stf_sac/egcn, env: stf_highway}, model: "EGCN-SAC", paper: {success: 100, crash: 0, overtime: 0, reward: 354.96, time: 7.52}}
        - {select: {experiment: stf_sac/bilstm, env: stf_highway}, model: "Bi-SAC", paper: {success: 69, crash: 1, overtime: 30, reward: 336.78, time: 10.84}}
        - {select: {experiment: stf_sac/none, env: stf_highway}, model: "SAC, no predictor (not in the paper)"}
      contrasts:
        - {label: "STF-SAC − SAC without a predictor", a: {select: {experiment: stf_sac/stf, env: stf_highway}}, b: {select: {experiment: stf_sac/none, env: stf_highway}}}
    intersection:
      kind: ablation
      title: "STF-SAC intersection table: the arterial-road intersection: success, crash and overtime rates (%), average test reward and time (s), mean, std and 95% CI over seeds; paper_*: the paper's row"
      out: results/stf_sac
      file: intersection
      digits: 2
      label_columns: [model]
      reference: {select: {experiment: stf_sac/stf, env: stf_intersection}}
      metrics:
        - {column: success, path: per_scenario.stf_intersection.success_rate, scale: 100.0}
        - {column: crash, path: per_scenario.stf_intersection.crash_rate, scale: 100.0}
        - {column: overtime, path: per_scenario.stf_intersection.overtime_rate, scale: 100.0}
        - {column: reward, path: per_scenario.stf_intersection.avg_reward}
        - {column: time, path: per_scenario.stf_intersection.avg_time}
      rows:
        - {select: {experiment: stf_sac/stf, env: stf_intersection}, model: "STF-SAC (ours)", paper: {success: 100, crash: 0, overtime: 0, reward: 267.64, time: 3.06}}
        - {select: {experiment: stf_sac/egcn, env: stf_intersection}, model: "EGCN-SAC", paper: {success: 60, crash: 40, overtime: 0, reward: 92.83, time: 3.26}}
        - {select: {experiment: stf_sac/bilstm, env: stf_intersection}, model: "Bi-SAC", paper: {success: 30, crash: 70, overtime: 0, reward: 73.01, time: 4.29}}
        - {select: {experiment: stf_sac/none, env: stf_intersection}, model: "SAC, no predictor (not in the paper)"}
      contrasts:
        - {label: "STF-SAC − SAC without a predictor", a: {select: {experiment: stf_sac/stf, env: stf_intersection}}, b: {select: {experiment: stf_sac/none, env: stf_intersection}}}
    obstacles_ac:
      kind: ablation
      title: "STF-SAC obstacle table, setup A, C (2 obstacle vehicles): success, crash and overtime rates (%), average test reward and time (s), mean, std and 95% CI over seeds; paper_*: the paper's row"
      out: results/stf_sac
      file: obstacles_ac
      digits: 2
      label_columns: [model]
      # one obstacle job drives the three setups: DS, SR, MA and every paired difference from
      # this setup's episodes alone (its per_scenario table), not the jobs' pooled overall
      scenarios: [stf_obstacles_ac]
      reference: {select: {experiment: stf_sac/stf, env: stf_obstacles}}
      metrics:
        - {column: success, path: per_scenario.stf_obstacles_ac.success_rate, scale: 100.0}
        - {column: crash, path: per_scenario.stf_obstacles_ac.crash_rate, scale: 100.0}
        - {column: overtime, path: per_scenario.stf_obstacles_ac.overtime_rate, scale: 100.0}
        - {column: reward, path: per_scenario.stf_obstacles_ac.avg_reward}
        - {column: time, path: per_scenario.stf_obstacles_ac.avg_time}
      rows:
        - {select: {experiment: stf_sac/stf, env: stf_obstacles}, model: "STF-SAC (ours)", paper: {success: 99, crash: 1, overtime: 0, reward: 419.71, time: 6.37}}
        - {select: {experiment: stf_sac/egcn, env: stf_obstacles}, model: "EGCN-SAC", paper: {success: 100, crash: 0, overtime: 0, reward: 409.75, time: 7.0}}
        - {select: {experiment: stf_sac/bilstm, env: stf_obstacles}, model: "Bi-SAC", paper: {success: 97, crash: 3, overtime: 0, reward: 228.68, time: 8.56}}
        - {select: {experiment: stf_sac/none, env: stf_obstacles}, model: "SAC, no predictor (not in the paper)"}
      contrasts:
        - {label: "STF-SAC − SAC without a predictor", a: {select: {experiment: stf_sac/stf, env: stf_obstacles}}, b: {select: {experiment: stf_sac/none, env: stf_obstacles}}}
    obstacles_acd:
      kind: ablation
      title: "STF-SAC obstacle table, setup A, C, D (3 obstacle vehicles): success, crash and overtime rates (%), average test reward and time (s), mean, std and 95% CI over seeds; paper_*: the paper's row"
      out: results/stf_sac
      file: obstacles_acd
      digits: 2
      label_columns: [model]
      # one obstacle job drives the three setups: DS, SR, MA and every paired difference from
      # this setup's episodes alone (its per_scenario table), not the jobs' pooled overall
      scenarios: [stf_obstacles_acd]
      reference: {select: {experiment: stf_sac/stf, env: stf_obstacles}}
      metrics:
        - {column: success, path: per_scenario.stf_obstacles_acd.success_rate, scale: 100.0}
        - {column: crash, path: per_scenario.stf_obstacles_acd.crash_rate, scale: 100.0}
        - {column: overtime, path: per_scenario.stf_obstacles_acd.overtime_rate, scale: 100.0}
        - {column: reward, path: per_scenario.stf_obstacles_acd.avg_reward}
        - {column: time, path: per_scenario.stf_obstacles_acd.avg_time}
      rows:
        - {select: {experiment: stf_sac/stf, env: stf_obstacles}, model: "STF-SAC (ours)", paper: {success: 95, crash: 5, overtime: 0, reward: 382.67, time: 5.28}}
        - {select: {experiment: stf_sac/egcn, env: stf_obstacles}, model: "EGCN-SAC", paper: {success: 90, crash: 10, overtime: 0, reward: 251.11, time: 2.93}}
        - {select: {experiment: stf_sac/bilstm, env: stf_obstacles}, model: "Bi-SAC", paper: {success: 75, crash: 25, overtime: 0, reward: 205.11, time: 4.94}}
        - {select: {experiment: stf_sac/none, env: stf_obstacles}, model: "SAC, no predictor (not in the paper)"}
      contrasts:
        - {label: "STF-SAC − SAC without a predictor", a: {select: {experiment: stf_sac/stf, env: stf_obstacles}}, b: {select: {experiment: stf_sac/none, env: stf_obstacles}}}
    obstacles_abcd:
      kind: ablation
      title: "STF-SAC obstacle table, setup A, B, C, D (4 obstacle vehicles): success, crash and overtime rates (%), average test reward and time (s), mean, std and 95% CI over seeds; paper_*: the paper's row"
      out: results/stf_sac
      file: obstacles_abcd
      digits: 2
      label_columns: [model]
      # one obstacle job drives the three setups: DS, SR, MA and every paired difference from
      # this setup's episodes alone (its per_scenario table), not the jobs' pooled overall
      scenarios: [stf_obstacles_abcd]
      reference: {select: {experiment: stf_sac/stf, env: stf_obstacles}}
      metrics:
        - {column: success, path: per_scenario.stf_obstacles_abcd.success_rate, scale: 100.0}
        - {column: crash, path: per_scenario.stf_obstacles_abcd.crash_rate, scale: 100.0}
        - {column: overtime, path: per_scenario.stf_obstacles_abcd.overtime_rate, scale: 100.0}
        - {column: reward, path: per_scenario.stf_obstacles_abcd.avg_reward}
        - {column: time, path: per_scenario.stf_obstacles_abcd.avg_time}
      rows:
        - {select: {experiment: stf_sac/stf, env: stf_obstacles}, model: "STF-SAC (ours)", paper: {success: 76, crash: 24, overtime: 0, reward: 286.36, time: 7.0}}
        - {select: {experiment: stf_sac/egcn, env: stf_obstacles}, model: "EGCN-SAC", paper: {success: 65, crash: 35, overtime: 0, reward: 175.31, time: 2.99}}
        - {select: {experiment: stf_sac/bilstm, env: stf_obstacles}, model: "Bi-SAC", paper: {success: 54, crash: 30, overtime: 16, reward: 122.62, time: 3.27}}
        - {select: {experiment: stf_sac/none, env: stf_obstacles}, model: "SAC, no predictor (not in the paper)"}
      contrasts:
        - {label: "STF-SAC − SAC without a predictor", a: {select: {experiment: stf_sac/stf, env: stf_obstacles}}, b: {select: {experiment: stf_sac/none, env: stf_obstacles}}}
