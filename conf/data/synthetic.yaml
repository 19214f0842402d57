# TEST DATA generated in code (drivelab.data.synthetic): the real schema, not expert driving.
defaults:  # the typed schema (drivelab.config.schema): a wrong type fails before any work
  - /drivelab_schema/data_synthetic@_here_
  - _self_
_target_: drivelab.data.DrivingDataModule
batch_size: 32
num_workers: 0
batching: windows   # synthetic windows are independent (no episodes to cut chunks from)
seed: ${seed}
# widths the model YAMLs interpolate; checked against what the source yields
spec:
  image_channels: 3
  image_size: 64
  ego_dim: 5        # speed, heading, steering, acceleration, lateral offset
  goal_dim: 5       # command one-hot (left, straight, right) + goal (x, y)
  horizon: 4        # future waypoints at 2 Hz (TEX-Drive Sec. 4.1)
  history: 4        # K1 history frames per window
  stride: 5         # one history frame every `stride` control steps
source:
  _target_: drivelab.data.synthetic.SyntheticSource
  spec: ${..spec}
  train_windows: 1024
  val_windows: 256
  seed: ${seed}
  leader_probability: 0.5
