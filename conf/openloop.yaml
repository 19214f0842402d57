# python -m drivelab.openloop ckpt=PATH | agent=constant_velocity [data.root=DIR]: open-loop
#   metrics (L2 per horizon step, Avg. L2, ADE, FDE, collision rate, FPS) on the val split.
defaults:
  - train
  - _self_

task_name: openloop
agent: checkpoint   # checkpoint (needs ckpt=PATH) | constant_velocity (eval.reference_planner)
ckpt: null
openloop:
  batch_size: ${data.batch_size}  # the eval batch (also the second FPS measurement)
  max_windows: null   # null: every val window; N: N windows evenly spaced over the split
  window_stride: 1    # a window every this many 10 Hz steps
  num_workers: 0      # DataLoader processes reading the shards
  device: cpu         # cpu | cuda | auto (cuda when available)
  ego_length: 5.0     # the ego box of the collision test (highway-env's Vehicle.LENGTH)
  ego_width: 2.0      # (highway-env's Vehicle.WIDTH); neighbours use their logged length
  fps:                # model forward only (no data loading), after `warmup` calls
    warmup: 3
    min_iters: 10     # at least this many timed calls ...
    min_seconds: 1.0  # ... and at least this long
