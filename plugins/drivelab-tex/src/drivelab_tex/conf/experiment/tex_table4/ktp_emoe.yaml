# @package _global_
# TEX-Drive Table 4 row: KTP ✓, E-MoE ✓ (paper, Bench2Drive: DS 68.22, SR 40.62, MA 45.09).
defaults:
  - /experiment/tex_base
  - override /model/temporal: ktp
  - override /model/planner: emoe
  - _self_

task_name: tex_ktp_emoe
