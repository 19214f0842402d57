# python -m drivelab.openloop ckpt=PATH | agent=constant_velocity [data.root=DIR]: open-loop
#   metrics (L2 per horizon step, Avg. L2, ADE, FDE, collision rate, trust-region score, FPS)
#   on the val split.
defaults:
  - raters   # the training config + the rater settings (for trust_region.compute_references)
  - /drivelab_schema/openloop@openloop  # its typed schema (drivelab.config.schema)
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
  # Trust-region score against rater references (drivelab.eval.trust_region,
  # docs/openloop-score.md): a prediction inside both trust regions of a reference, at the
  # middle (1 s) and the end (2 s) of the horizon, scores its quality (0-10); outside,
  # quality * decay ** (normalised distance - 1), at least `floor`.
  trust_region:
    references: null          # null: <data.root>/raters/references.npz (python -m drivelab.raters)
    compute_references: false # true: build missing or stale references first (raters.* settings)
    lateral: [0.5, 1.0]       # m, across the reference's direction of travel, at 1 s and 2 s
    longitudinal: [2.0, 4.0]  # m, along it, at 1 s and 2 s
    speed_scale:              # thresholds x scale_low at <= speed_low m/s, linear up to
      speed_low: 1.4          #   x scale_high at >= speed_high m/s (WOD-E2E's RFS)
      speed_high: 11.0
      scale_low: 0.5
      scale_high: 1.0
    decay: 0.1                # score multiplier per threshold width outside
    floor: 4.0                # the lowest score
