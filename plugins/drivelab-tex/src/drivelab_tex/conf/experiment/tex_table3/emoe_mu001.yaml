# @package _global_
# TEX-Drive Table 3 variant (sweeps/tex_table3.yaml, make routing): the full model (KTP +
# E-MoE) with memory momentum mu = 0.01 (Eq. 5; the default 0.05). Everything else is the
# paper's mechanism (experiment=tex_drive).
defaults:
  - /experiment/tex_drive
  - _self_

model:
  planner:
    momentum: 0.01
