# python -m drivelab.evaluate agent=expert|oracle|constant_velocity|checkpoint [ckpt=PATH]
#   [episodes=N] [scale=...]: the training config plus what to drive.
defaults:
  - train
  - _self_

task_name: evaluate
agent: checkpoint
ckpt: null
episodes: null   # per scenario; null: eval.episodes_per_scenario (set by scale)
