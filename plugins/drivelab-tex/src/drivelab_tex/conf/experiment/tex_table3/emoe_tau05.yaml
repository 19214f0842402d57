# @package _global_
# TEX-Drive Table 3 variant (sweeps/tex_table3.yaml, make routing): the full model (KTP +
# E-MoE) with routing temperature tau = 0.5: R_t = softmax(s_t / 0.5) (Eq. 4 has tau = 1).
# Everything else is the paper's mechanism (experiment=tex_drive).
defaults:
  - /experiment/tex_drive
  - _self_

model:
  planner:
    temperature: 0.5
