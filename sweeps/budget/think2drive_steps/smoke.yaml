# @package _global_
# sweeps/think2drive_steps.yaml at scale=smoke (tests, config checks): the largest budget, 240
# env steps (conf/rl_scale/smoke.yaml's rl.env_steps), so the grid is 60, 120, 240, each a
# whole number of vector steps of the 2 envs; the smoke Dreamer and SAC start learning after
# 40 (dreamer.learning_starts, dreamer.sac_learning_starts).
steps_max: 240
