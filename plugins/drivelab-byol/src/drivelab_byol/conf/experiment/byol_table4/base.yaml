# @package _global_
# BYOL-Drive Table 4 row "Base" (paper, CARLA Town05 Long: DS 39.1, RC 65.6, IS 0.53).
defaults:
  - /experiment/byol/base
  - _self_

task_name: byol_base
model:
  temporal:
    predict: false   # U_φ and the EMA target branch only where L_pred trains them
  losses:   # λ1 L_pred + λ2 L_BeV + λ3 L_policy (paper: λ 1.0 / 0.5 / 0.1, Table 2)
    - {name: waypoint_mse, weight: 0.1}
