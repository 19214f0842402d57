# @package _global_
# Seconds: a few hundred env steps, tiny networks (tests, config checks).
rl:
  env_steps: 240
  num_envs: 2
  learning_starts: 64
  buffer_size: 1000
  steps_per_epoch: 30
sac_size:  # model=sac's networks and batch (conf/model/planner/sac.yaml reads them)
  hidden: [32, 32]
  batch_size: 32
trainer:
  log_every_n_steps: 1
eval:
  episodes_per_scenario: 1
  gifs_per_scenario: 0
sac_study:  # sweeps/stf_sac.yaml's per-job sizes
  env_steps: 240
  learning_starts: 64
  hidden: [32, 32]
  episodes: 1
dreamer:  # experiment=think2drive's sizes and budgets (docs/think2drive.md)
  env_steps: 200
  time_budget_s: null
  learning_starts: 40
  updates_per_step: 0.05
  buffer_size: 2000
  steps_per_epoch: 40
  replay_priority: 0.0
  bev_size: 16
  bev_resolution: 4.0
  multiplier: 4
  units: 16
  deter: 16
  stoch: 4
  classes: 4
  layers: 1
  batch_size: 4
  sequence_length: 8
  model_lr: 1.0e-4
  actor_lr: 3.0e-5
  critic_lr: 3.0e-5
  reset_every: 0
  episodes: 1          # evaluation episodes per scenario
  bricks_env_steps: 200    # sweeps/think2drive_bricks.yaml: env steps per job
  bricks_reset_every: 4  # brick=all: gradient steps between actor resets
  sac_learning_starts: 40
  reset_parts: [actor]
