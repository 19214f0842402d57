# @package _global_
# The CPU reproduction on a 2-core machine (minutes per run; each study <= 90 min, docs/results.md).
scale_name: small
# 76,800 training windows per run (4.8x the 16k of the first reproduction): 1200 steps of the
# data config's 64 windows (conf/data/expert.yaml; experiments may change the batch size, the
# budget and the learning rate follow it: model.optimizer.lr_scaling)
windows_budget: 76800
model:
  width: 64
trainer:
  max_epochs: -1      # windows_budget decides (trainer.max_steps)
  # validate (and keep best.ckpt) 4 times, the last at the last step, not at epoch ends
  val_check_interval: ${drivelab_steps:${windows_budget},${data.batch_size},4}
  check_val_every_n_epoch: null
collect:
  episodes_per_scenario: 24
eval:
  episodes_per_scenario: 6
