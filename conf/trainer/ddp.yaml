# Several devices on one node through Lightning's own DDP strategy (GPU users:
# trainer=ddp trainer.devices=4). Inside Hydra multiruns prefer ddp_spawn (LHT #393).
defaults:
  - default
accelerator: auto
devices: auto
strategy: ddp
