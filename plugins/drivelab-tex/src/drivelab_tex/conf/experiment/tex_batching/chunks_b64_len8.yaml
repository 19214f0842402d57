# @package _global_
# Batching study (sweeps/tex_batching.yaml): TEX-Drive (KTP + E-MoE) with chunk batches of 64
# windows cut into chunks of at most 8 windows (more episodes per batch, more history-only
# frames).
# Every row sees the scale's windows_budget; the learning rate follows the batch size
# (model.optimizer.lr_scaling, sqrt by default).
defaults:
  - /experiment/tex_drive
  - _self_

data:
  batching: chunks
  batch_size: 64
  chunks:
    length: 8
