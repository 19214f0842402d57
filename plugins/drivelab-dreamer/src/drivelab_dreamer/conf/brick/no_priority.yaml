# @package _global_
# Without termination-priority replay: uniform sequence windows only.
defaults:
  - all
rl:
  replay_priority: 0.0
