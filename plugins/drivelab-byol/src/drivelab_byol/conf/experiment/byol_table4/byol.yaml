# @package _global_
# BYOL-Drive Table 4 row "Base + BYOL" (paper, CARLA Town05 Long: DS 41.6, RC 67.6, IS 0.62).
defaults:
  - /experiment/byol/base
  - _self_

task_name: byol_byol
model:
  temporal:
    predict: true   # U_φ and the EMA target branch only where L_pred trains them
  losses:   # λ1 L_pred + λ2 L_BeV + λ3 L_policy (paper: λ 1.0 / 0.5 / 0.1, Table 2)
    - {name: waypoint_mse, weight: 0.1}
    - {name: byol_pred, weight: 1.0}
