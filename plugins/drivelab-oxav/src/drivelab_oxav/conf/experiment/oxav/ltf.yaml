# @package _global_
# Open X-AV Table 2, row "LTF": the deterministic waypoint decoder, L1 loss (navsim).
#   python -m drivelab.pipeline experiment=oxav/ltf
defaults:
  - /experiment/oxav/base
  - override /model/planner: ltf
  - _self_

task_name: oxav_ltf
model:
  losses:
    - name: trajectory_l1
      weight: 1.0
