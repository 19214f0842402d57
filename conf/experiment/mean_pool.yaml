# @package _global_
# The MLP planner with mean pooling instead of attention pooling over the tokens.
task_name: mean_pool
model:
  planner:
    pool: mean
