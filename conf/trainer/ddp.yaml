# Several devices on one node through Lightning's own DDP strategy (GPU users:
# trainer=ddp trainer.devices=4). Inside Hydra multiruns prefer ddp_spawn (LHT #393).
defaults:
  - default
accelerator: auto
devices: auto
strategy: ddp
# drivelab's DataModule splits the data across processes itself (window and chunk batches,
# the same number of batches on every rank), so Lightning must not swap its samplers
use_distributed_sampler: false
