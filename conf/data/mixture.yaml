# Open X-AV's dataset mixture (Sec. 2.2, 3.2, Table 1): four expert datasets that differ in
# camera and in auxiliary labels, one of them the target (drivelab.data.mixture,
# docs/multi-source.md). Collect them with `python -m drivelab.data.mixture collect scale=...`.
# Its schema (drivelab.config.schema.OnDiskDataSchema) holds each key's type, range and the
# defaults every data option shares (_target_, seed, the spec widths and ego inputs, as
# conf/data/expert.yaml; a source stored at another image size is resized to
# spec.image_size): a wrong type or value fails before any work.
defaults:
  - /drivelab_schema/data_mixture@_here_
  - _self_
batch_size: 64   # windows per batch; the per-source shares are of this (data.source.target_share)
num_workers: 2
# the mixture composes its own batches of windows (MixtureBatchSampler); chunks are refused
batching: windows
# no single dataset: every source has its own root below (the collector reads those)
root: null
source:
  _target_: drivelab.data.mixture.MixtureSource
  spec: ${..spec}
  # the sources of this training stage (null: all of them)
  use: null
  # null: pre-training, every batch split evenly across the used sources; a fraction in
  # [0.3, 1]: post-training, ceil(share * batch_size) target rows per batch, the rest split
  # evenly across the used auxiliary sources (the paper keeps >= 30% target samples)
  target_share: null
  # whose waypoints train the planner (batch["has_trajectory"]): all | target
  trajectory_sources: all
  # EpisodeSource's options, for each used source (train_windows / val_windows cap each
  # source; val is the target's val windows)
  include_failed: false
  skip_perturbed: true
  verify: size
  max_episodes: null
  train_windows: null
  val_windows: null
  window_stride: 1
  full_horizon: true
  # name -> dataset; the order is batch["source"]. labels: the auxiliary labels it provides
  # (subset of [bev, boxes]; [] trajectories only), read only where declared. collect: its
  # collection (scenarios, episodes_per_scenario per scale, first_seed: disjoint seed
  # ranges, camera: collect.camera), everything else from conf/collect/default.yaml.
  sources:
    target:
      about: WOD-E2E-like target, trajectories only
      role: target
      labels: []
      root: ${paths.data_dir}/oxav-target-${scale_name}
      image_size: null   # collected at data.spec.image_size
      collect:
        scenarios: null  # every scenario of the suite
        episodes_per_scenario: {smoke: 2, small: 12, paper: 111}
        first_seed: 0
        camera: null     # the default camera (the evaluation's)
        val_fraction: 0.2  # the open-loop evaluation split (WOD-E2E: 479 val / 2037 train)
    synth:
      about: CARLA-like, simulated and fully annotated, another camera
      role: aux
      labels: [bev, boxes]
      root: ${paths.data_dir}/oxav-synth-${scale_name}
      image_size: null
      collect:
        scenarios: [ramp_merge, main_road_merge, overtake, hard_brake, cut_in]  # highway
        episodes_per_scenario: {smoke: 2, small: 10, paper: 60}
        first_seed: 20000
        camera: {scaling: 3.5, colour_gain: [0.8, 1.0, 1.25], colour_offset: null}
    plan:
      about: NAVSIM-like, planning-centric, boxes
      role: aux
      labels: [boxes]
      root: ${paths.data_dir}/oxav-plan-${scale_name}
      image_size: null
      collect:
        scenarios: [intersection, roundabout, traffic_light, speed_limit]  # junctions, signs
        episodes_per_scenario: {smoke: 2, small: 10, paper: 60}
        first_seed: 40000
        camera: null
    percep:
      about: WOD-P-like, the target's camera, BEV maps
      role: aux
      labels: [bev]
      root: ${paths.data_dir}/oxav-percep-${scale_name}
      image_size: null
      collect:
        scenarios: null
        episodes_per_scenario: {smoke: 1, small: 8, paper: 60}
        first_seed: 60000
        camera: null
