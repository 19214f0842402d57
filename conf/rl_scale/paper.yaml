# @package _global_
# GPU / cluster budgets (the paper's training length is not in its surviving text).
rl:
  env_steps: 200000
  steps_per_epoch: 2500
sac_study:  # sweeps/stf_sac.yaml's per-job sizes: the paper's networks
  env_steps: 200000
  learning_starts: 1000
  hidden: [256, 256]
  episodes: 100        # the paper's test count
dreamer:  # experiment=think2drive for a GPU: DreamerV3's "large" world model, Table 5's BEV
  env_steps: 2000000
  time_budget_s: null
  learning_starts: 5000
  updates_per_step: 0.015625  # train ratio 64 at batch 16 x 64 (the reproduction's CARLA config)
  buffer_size: 300000
  steps_per_epoch: 2500
  replay_priority: 0.5
  bev_size: 128
  bev_resolution: 0.5
  multiplier: 64
  units: 768
  deter: 2048
  stoch: 32
  classes: 32
  layers: 4
  batch_size: 16
  sequence_length: 64
  model_lr: 1.0e-4
  actor_lr: 3.0e-5
  critic_lr: 3.0e-5
  reset_every: 0
  episodes: 100          # evaluation episodes per scenario
  bricks_env_steps: 500000    # sweeps/think2drive_bricks.yaml: env steps per job (a quarter of the run)
  bricks_reset_every: 20000  # brick=all: gradient steps between actor resets
  sac_learning_starts: 1000
  reset_parts: [actor]
