# Think2Drive's bricks ablation (Li et al. 2024, Fig. 3; docs/results-think2drive.md): the
# Dreamer with every brick (brick=all), and with one removed per job (brick/: termination-
# priority replay, resetting, the steering cost, scenario sampling), seed 0 (more seeds:
# hydra.sweeper.params.seed=0,1,2); the figure is the training success rate against env
# steps, one curve per job.
#   make dreamer-bricks SCALE=small   # the sweep, then results/think2drive/bricks.{png,csv}
# Each job trains for dreamer.bricks_env_steps (small: 10,000, about 15 minutes alone: 5 jobs
# in about 80 minutes), one at a time (the make target passes hydra.launcher.n_jobs=1). The
# budget counts env steps, not seconds, so the curves compare bricks at equal experience
# whatever else shares the machine (Fig. 3's x axis is steps).
defaults:
  - rl
  - base/study  # what the studies share (sweeps/base/study.yaml)
  - brick: all
  - _self_
  - override /experiment: think2drive/dreamer

task_name: think2drive_bricks
evaluate: false    # the figure reads the training curves (csv/metrics.csv)
rl:
  env_steps: ${dreamer.bricks_env_steps}
  time_budget_s: null

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.brick}/seed_${seed}
  sweeper:
    params:
      brick: all,no_priority,no_reset,no_steer_cost,no_sampling
