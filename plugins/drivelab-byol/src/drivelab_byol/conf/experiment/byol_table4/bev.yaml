# @package _global_
# BYOL-Drive Table 4 row "Base + BeV" (paper, CARLA Town05 Long: DS 55.6, RC 83.2, IS 0.67).
defaults:
  - /experiment/byol/base
  - _self_

task_name: byol_bev
model:
  temporal:
    predict: false   # U_φ and the EMA target branch only where L_pred trains them
  losses:   # λ1 L_pred + λ2 L_BeV + λ3 L_policy (paper: λ 1.0 / 0.5 / 0.1, Table 2)
    - {name: waypoint_mse, weight: 0.1}
    - {name: byol_bev, weight: 0.5, state_channels: "${model.encoder.state_channels}", hidden_dim: "${model.temporal.hidden}", grid: "${model.encoder.grid}", resolution: "${model.encoder.resolution}", ahead: "${model.encoder.ahead}"}
