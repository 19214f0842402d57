# wandb in offline mode (no account, no network: `wandb sync` later if you want) + CSV.
defaults:
  - csv
  - _self_
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: drivelab
  name: ${task_name}
  save_dir: ${paths.output_dir}
  offline: true
  log_model: false
