# @package _global_
# TEX-Drive Table 4 row: KTP TP, E-MoE ✗ (paper, Bench2Drive: DS 57.86, SR 25.00, MA 20.83).
defaults:
  - /experiment/tex_base
  - override /model/temporal: tp
  - override /model/planner: single
  - _self_

task_name: tex_tp_single
