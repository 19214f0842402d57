# @package _global_
# TEX-Drive Table 4 row: KTP TP, E-MoE MoE (paper, Bench2Drive: DS 58.27, SR 31.25, MA 33.59).
defaults:
  - /experiment/tex_base
  - override /model/temporal: tp
  - override /model/planner: moe
  - _self_

task_name: tex_tp_moe
model:
  losses:
    - name: waypoint_l1
      weight: 1.0
    - name: moe_balance   # Switch-style load balance on the gate's full softmax
      weight: 0.01
