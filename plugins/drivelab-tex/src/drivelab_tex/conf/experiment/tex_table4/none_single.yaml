# @package _global_
# TEX-Drive Table 4 row: KTP ✗, E-MoE ✗ (paper, Bench2Drive: DS 53.77, SR 21.81, MA 19.59).
defaults:
  - /experiment/tex_base
  - override /model/temporal: none
  - override /model/planner: single
  - _self_

task_name: tex_none_single
