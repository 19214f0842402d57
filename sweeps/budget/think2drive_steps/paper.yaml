# @package _global_
# sweeps/think2drive_steps.yaml at scale=paper (a GPU): the largest budget, 500k env steps, so
# the grid is 125k, 250k, 500k; 500k is the bricks ablation's per-job budget (a quarter of the
# paper-scale run: conf/rl_scale/paper.yaml dreamer.bricks_env_steps).
steps_max: 500000
