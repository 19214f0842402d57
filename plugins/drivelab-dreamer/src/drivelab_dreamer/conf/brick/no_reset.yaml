# @package _global_
# Without resetting: the actor keeps its weights for the whole run.
model:
  planner:
    reset_every: 0
