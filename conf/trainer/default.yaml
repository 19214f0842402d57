defaults:  # the typed schema (drivelab.config.schema): a wrong type fails before any work
  - /drivelab_schema/trainer@_here_
  - _self_
_target_: lightning.Trainer
accelerator: auto
devices: 1
max_epochs: 10
max_steps: ${drivelab_steps:${windows_budget},${data.batch_size}}  # -1 without windows_budget
deterministic: warn   # repeatable CPU runs; warns (not fails) for CUDA ops without one
gradient_clip_val: 1.0
precision: 32-true  # bf16-mixed: autocast to bfloat16 (CPU and GPU); 16-mixed: float16 + loss scaling (GPU)
log_every_n_steps: 10
num_sanity_val_steps: 0
enable_model_summary: false
