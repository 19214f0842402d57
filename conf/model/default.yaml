# The composed model: encoder per frame -> temporal over the K1 history -> planner -> losses.
defaults:
  - encoder: cnn
  - temporal: none
  - planner: mlp
  - _self_

width: 64  # d, the token width shared by encoder, temporal and planner
compile: false  # true: torch.compile each component (drivelab.compiling); or {backend: ..., mode: ...}
history_grad: true  # false: encode the K1 history frames without gradient (drivelab.model)
losses:
  - name: waypoint_l1
    weight: 1.0
optimizer:
  lr: 1.0e-3             # at reference_batch windows per batch
  lr_scaling: sqrt       # none | sqrt | linear: lr * (batch_size / reference_batch) ** (0 | 1/2 | 1)
  reference_batch: 32
  batch_size: ${data.batch_size}
  weight_decay: 1.0e-4
  schedule: cosine  # cosine | constant
  fused: true       # one fused AdamW kernel (CPU and CUDA); false: torch's default (foreach)
