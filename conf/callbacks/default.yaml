checkpoint:  # best.ckpt: the lowest val/loss so far (what drivelab.commands.pipeline evaluates)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/loss
  mode: min
  save_top_k: 1
  save_last: false
  auto_insert_metric_name: false
last:  # last.ckpt: the latest state at every epoch end (a killed run resumes from it). Not
       # save_last of the best checkpoint: that copy is only written when val/loss improves
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  save_on_train_epoch_end: true
  enable_version_counter: false
  auto_insert_metric_name: false
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
progress:  # Lightning's Rich bar, updated and redrawn at most 4 times a second (Rich's own
  # default): Lightning's per-batch updates and up to 100 redraws a second cost about 5 % of a
  # `small` CPU step (drivelab.training.progress, docs/performance.md)
  _target_: drivelab.training.progress.RichProgressBar
  refresh_rate: 4
