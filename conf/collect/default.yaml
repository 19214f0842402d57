# Expert demonstrations (python -m drivelab.collect): episodes per scenario come from scale.
defaults:  # the typed schema (drivelab.config.schema): a wrong type fails before any work
  - /drivelab_schema/collect@_here_
  - _self_
scenarios: null            # null: every scenario of drivelab.sim.suite.SCENARIOS
episodes_per_scenario: 20
first_seed: 0              # training seeds are first_seed .. first_seed + n - 1
in_pipeline: true         # make train collects what is missing; sweeps set false (collect once, first)
val_fraction: 0.05         # per scenario, by episode (Bench2Drive's 950/50 mix)
recorder:
  image_size: ${data.spec.image_size}
  neighbours: 8
# camera (optional, not a key here so that the default config hash stays what it was): another
# sensor for this dataset, recorded in its manifest, never seen by evaluation --
#   +collect.camera.scaling=3.5                  render zoom, px/m (null: base 2.5)
#   '+collect.camera.colour_gain=[0.8,1.0,1.25]'  per-channel gain on the stored RGB
#   '+collect.camera.colour_offset=[0,0,10]'      per-channel offset (uint8, clipped)
# (drivelab.sim.record.camera_settings; conf/data/mixture.yaml sets one per source)
# sensors (optional, not keys here either; absent: [topdown], the `image` field) -- more cameras,
# each in its own shard field, recorded in the manifest (docs/sensors.md):
#   '+collect.sensors=[topdown,front]'   also the forward pinhole camera (field `front`)
#   +collect.front.fov=60 ...            its FrontCamera arguments (size: recorder.image_size)
# Recovery data (drivelab.sim.noise): in a fraction of the episodes the executed action is
# perturbed for a few steps now and then; the stored action stays the expert's, and training
# uses only steps whose 2 s label horizon is noise-free. episode_fraction: 0 turns it off.
noise:
  episode_fraction: 1.0
  start_prob: 0.06     # per step, when no perturbation is running
  min_steps: 3
  max_steps: 8
  steer: 0.3           # peak |steering offset|, ContinuousAction units ([-1, 1]): ~0.2-2 m off
  accel: 0.3           # peak |acceleration offset|
