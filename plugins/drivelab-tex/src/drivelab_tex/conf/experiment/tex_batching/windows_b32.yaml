# @package _global_
# Batching study (sweeps/tex_batching.yaml): TEX-Drive (KTP + E-MoE) with window batches of 32
# (each window encodes its K1 + 1 frames; the first reproduction's path).
# Every row sees the scale's windows_budget; the learning rate follows the batch size
# (model.optimizer.lr_scaling, sqrt by default).
defaults:
  - /experiment/tex_drive
  - _self_

data:
  batching: windows
  batch_size: 32

