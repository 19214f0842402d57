# @package _global_
# BYOL-Drive, the full model (plugin drivelab-byol): the world model trained with
# λ1 L_pred + λ2 L_BeV + λ3 L_policy on the front camera (= experiment/byol_table4/full).
#   make train EXPERIMENT=byol_drive   (collects the front-camera dataset if absent)
defaults:
  - /experiment/byol_table4/full
  - _self_

task_name: byol_drive
