# @package _global_
# The CPU reproduction on a 2-core machine (minutes).
scale_name: small
data:
  batch_size: 32
  source:
    train_windows: 2048
    val_windows: 256
model:
  width: 64
trainer:
  max_epochs: 8
collect:
  episodes_per_scenario: 24
eval:
  episodes_per_scenario: 3
