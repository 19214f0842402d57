# @package _global_
# Seconds on a laptop CPU: for tests and for checking a config end to end.
scale_name: smoke
data:
  batch_size: 16
  spec:
    image_size: 32
  source:
    train_windows: 128
    val_windows: 32
model:
  width: 32
trainer:
  max_epochs: 4
  log_every_n_steps: 1
collect:
  episodes_per_scenario: 2
  val_fraction: 0.34  # a few episodes still give a validation split
eval:
  episodes_per_scenario: 1
