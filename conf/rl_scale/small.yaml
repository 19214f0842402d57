# @package _global_
# The 2-core CPU reproduction (docs/rl.md): 20k transitions per run, the paper's networks.
rl:
  env_steps: 20000
trainer:  # conf/scale/small.yaml's validation interval counts imitation windows: RL has none
  val_check_interval: 1.0
  check_val_every_n_epoch: 1
sac_study:  # sweeps/stf_sac.yaml's per-job sizes: 36 jobs on 2 cores (docs/results-stf.md)
  env_steps: 8000
  learning_starts: 500
  hidden: [128, 128]   # the paper's 256/256 at a quarter of the update cost
  episodes: 20         # evaluation episodes per scenario
dreamer:  # experiment=think2drive: 30 minutes of training on 2 cores (docs/think2drive.md)
  env_steps: 1000000     # the wall-clock budget ends the run first
  time_budget_s: 1800
  learning_starts: 2000
  updates_per_step: 0.125    # one gradient step per 8 env steps: replay ratio 512 / 8 = 64
  buffer_size: 100000
  steps_per_epoch: 1000
  replay_priority: 0.25
  bev_size: 32
  bev_resolution: 2.0
  multiplier: 16
  units: 128
  deter: 256
  stoch: 16
  classes: 16
  layers: 1
  batch_size: 16
  sequence_length: 32
  model_lr: 3.0e-4
  actor_lr: 3.0e-4       # 10x DreamerV3's: 30 minutes hold ~2,000 gradient steps
  critic_lr: 3.0e-4
  reset_every: 0          # a reset within ~2,000 steps undoes the run: the bricks study's own
  episodes: 20          # evaluation episodes per scenario
  bricks_env_steps: 10000    # sweeps/think2drive_bricks.yaml: env steps per job (~15 min alone)
  bricks_reset_every: 500  # brick=all: gradient steps between actor resets
  sac_learning_starts: 1000
  reset_parts: [actor]
