# @package _global_
# The papers' sizes: for a GPU or a cluster (hydra/launcher=submitit_slurm for sweeps).
scale_name: paper
data:
  batch_size: 64
  num_workers: 4
  spec:
    image_size: 128
  source:
    train_windows: 50000
    val_windows: 2500
model:
  width: 256
trainer:
  max_epochs: 30
collect:
  episodes_per_scenario: 111
eval:
  episodes_per_scenario: 20
