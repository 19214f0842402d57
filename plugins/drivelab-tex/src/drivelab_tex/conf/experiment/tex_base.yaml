# @package _global_
# What every TEX-Drive experiment shares (TEX-Drive Sec. 4.1): the perception
# encoder, K1 = 20 history frames sampled every 5 control steps, 4 waypoints at 2 Hz planned
# at 2 Hz. The rows of Table 4 (experiment/tex_table4/*) pick the temporal module and planner.
defaults:
  - override /model/encoder: tex

data:
  spec:
    history: 20   # K1
    stride: 5     # one history frame every 5 control steps (10 Hz -> 2 Hz)
    horizon: 4    # 4 waypoints at 2 Hz
model:
  history_grad: false  # the FIFO buffer's features: encoded once, no gradient (drivelab.model)
  losses:
    - name: waypoint_l1
      weight: 1.0
eval:
  plan_every: 5   # the planner runs at 2 Hz, the PID at 10 Hz
