# @package _global_
# Batching study (sweeps/tex_batching.yaml): TEX-Drive (KTP + E-MoE) with chunk batches of 256
# windows.
# Every row sees the scale's windows_budget; the learning rate follows the batch size
# (model.optimizer.lr_scaling, sqrt by default).
defaults:
  - /experiment/tex_drive
  - _self_

data:
  batching: chunks
  batch_size: 256

