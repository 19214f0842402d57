# @package _global_
# TEX-Drive, the full model: KTP (Eq. 1-2) + E-MoE (Eq. 3-7), the last row of Table 4.
#   python -m drivelab.pipeline experiment=tex_drive
defaults:
  - /experiment/tex_table4/ktp_emoe
  - _self_

task_name: tex_drive
