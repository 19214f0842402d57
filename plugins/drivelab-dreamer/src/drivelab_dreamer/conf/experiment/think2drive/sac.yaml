# @package _global_
# Think2Drive's model-free baseline (its Table 1 row "Roach": PPO with everything else the
# same): SAC (drivelab-stf) on the same env, reward (Eq. 8), scenarios and wall-clock budget
# as experiment=think2drive/dreamer. SAC reads the kinematic state (ego, goal, neighbours),
# not the BEV. Needs drivelab-stf installed (make setup installs every plugin).
defaults:
  - override /model: sac
  - override /env: think2drive

task_name: think2drive
rl:
  env_steps: ${dreamer.env_steps}
  time_budget_s: ${dreamer.time_budget_s}
  learning_starts: ${dreamer.sac_learning_starts}
  updates_per_step: 1.0
  buffer_size: ${dreamer.buffer_size}
  steps_per_epoch: ${dreamer.steps_per_epoch}
