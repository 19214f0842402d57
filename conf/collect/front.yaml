# Collection that also records the forward pinhole camera (docs/sensors.md; the field
# `front`, beside the top-down `image`), for data=expert_front. The camera's arguments are
# drivelab.sim.camera.FrontCamera's; its size follows the recorder's image size.
defaults:  # the typed schema (drivelab.config.schema)
  - default
  - /drivelab_schema/collect_front@_here_
  - _self_
sensors: [topdown, front]
front:
  fov: 90.0           # horizontal field of view, degrees
  mount_height: 1.5   # m above the ground
  mount_x: 0.0        # m forward of the ego centre
  pitch: 5.0          # degrees down
  max_distance: 80.0  # m drawn ahead
  supersample: 2      # rendered at 2x, area-averaged down
