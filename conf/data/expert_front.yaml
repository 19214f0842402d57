# Expert data seen through the front camera (docs/sensors.md): the same episodes as
# conf/data/expert.yaml in their own dataset, whose shards also hold the `front` field
# (collect=front records it); the model's `image` is that camera's frame.
defaults:  # the typed schema (drivelab.config.schema)
  - expert
  - /drivelab_schema/data_expert_front@_here_
  - _self_
root: ${paths.data_dir}/expert-${scale_name}-front
spec:
  sensor: front   # topdown | front (drivelab.schema.SENSORS)
