# @package _global_
# TEX-Drive Table 3 variant (sweeps/tex_table3.yaml, make routing): the full model (KTP +
# E-MoE) with the Switch load-balance loss on its routing (weight 0.01, as the MoE rows).
# Everything else is the paper's mechanism (experiment=tex_drive).
defaults:
  - /experiment/tex_drive
  - _self_

model:
  losses:
    - name: waypoint_l1
      weight: 1.0
    - name: moe_balance
      weight: 0.01
