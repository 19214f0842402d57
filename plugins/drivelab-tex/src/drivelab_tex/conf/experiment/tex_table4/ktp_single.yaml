# @package _global_
# TEX-Drive Table 4 row: KTP ✓, E-MoE ✗ (paper, Bench2Drive: DS 62.74, SR 34.38, MA 40.09).
defaults:
  - /experiment/tex_base
  - override /model/temporal: ktp
  - override /model/planner: single
  - _self_

task_name: tex_ktp_single
