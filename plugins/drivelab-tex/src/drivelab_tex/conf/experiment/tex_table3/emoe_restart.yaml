# @package _global_
# TEX-Drive Table 3 variant (sweeps/tex_table3.yaml, make routing): the full model (KTP +
# E-MoE) with memory restarts: a row nobody chose top-1 for 50 updates is re-seeded with a
# sample's f_proj(Z~). Everything else is the paper's mechanism (experiment=tex_drive).
defaults:
  - /experiment/tex_drive
  - _self_

model:
  planner:
    restart: 50
