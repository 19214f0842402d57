# @package _global_
# TEX-Drive Table 4 row: KTP ✗, E-MoE ✓ (paper, Bench2Drive: DS 61.72, SR 33.18, MA 37.14).
defaults:
  - /experiment/tex_base
  - override /model/temporal: none
  - override /model/planner: emoe
  - _self_

task_name: tex_none_emoe
