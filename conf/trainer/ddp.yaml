# Several devices on one node through Lightning's own DDP strategy (GPU users:
# trainer=ddp trainer.devices=4; a check without GPUs: trainer.devices=2
# trainer.accelerator=cpu, gloo). Inside Hydra multiruns prefer ddp_spawn (LHT #393).
# Only rank 0 writes the run dir. A model with a component that declares
# `ddp_find_unused_parameters = True` (the MoE planners) gets the strategy's
# find_unused_parameters variant from drivelab.training.trainer: nothing to set here.
defaults:
  - default
accelerator: auto
devices: auto
strategy: ddp
# drivelab's DataModule splits the data across processes itself (window and chunk batches,
# the same number of batches on every rank), so Lightning must not swap its samplers
use_distributed_sampler: false
