# @package _global_
# Without the steering cost: Eq. 8's alpha_st = 0.
defaults:
  - all
env:
  reward:
    alpha_steer: 0.0
