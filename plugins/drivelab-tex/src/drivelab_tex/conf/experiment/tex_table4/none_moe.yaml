# @package _global_
# TEX-Drive Table 4 row: KTP ✗, E-MoE MoE (paper, Bench2Drive: DS 55.15, SR 26.81, MA 21.37).
defaults:
  - /experiment/tex_base
  - override /model/temporal: none
  - override /model/planner: moe
  - _self_

task_name: tex_none_moe
model:
  losses:
    - name: waypoint_l1
      weight: 1.0
    - name: moe_balance   # Switch-style load balance on the gate's full softmax
      weight: 0.01
