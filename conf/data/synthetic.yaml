# TEST DATA generated in code (drivelab.data.synthetic): the real schema, not expert driving.
# Its schema (drivelab.config.schema.DataSchema) holds each key's type, range and the defaults
# every data option shares (_target_, seed, the spec widths, checked against what the source
# yields): a wrong type or value fails before any work.
defaults:
  - /drivelab_schema/data_synthetic@_here_
  - _self_
batch_size: 32
num_workers: 0
batching: windows   # synthetic windows are independent (no episodes to cut chunks from)
source:
  _target_: drivelab.data.synthetic.SyntheticSource
  spec: ${..spec}
  train_windows: 1024
  val_windows: 256
  seed: ${seed}
  leader_probability: 0.5
