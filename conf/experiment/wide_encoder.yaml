# @package _global_
# A wider CNN encoder (more channels per block).
task_name: wide_encoder
model:
  encoder:
    channels: [32, 64, 128]
