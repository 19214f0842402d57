# STF-SAC's trajectory predictors (docs/results-stf.md "Trajectory prediction"): one job trains
# one predictor on scenes cut from the expert dataset's neighbour log and scores it on the test
# episodes (drivelab_stf.predictor_train).
#   python -m drivelab_stf.predictor_train [predictor=stf|bilstm|transformer|egcn] [scale=smoke|small|paper] [seed=0]
# Its run dir: status.json, result.json, checkpoints/predictor.ckpt
# (drivelab.training.checkpoint.load_predictor), csv/metrics.csv.
defaults:
  - train        # drivelab's main config: paths, run dirs, scale (scale_name, data.root), seed, torch_threads
  - _self_
  - predictor: stf                       # conf/predictor/<name>.yaml: the network
  - predictor_scale@_global_: ${scale}   # conf/predictor_scale/<scale>.yaml: widths and budget

task_name: predictor_train
# the scenes (drivelab.data.tracks: associate -> episode_tracks -> cut_scenes)
tracks:
  root: ${data.root}   # the expert dataset (data/expert-<scale>)
  gate: 1.5            # m, association gate (drivelab.data.tracks.ASSOCIATION_GATE)
  steps: 2             # control steps per sample (drivelab.schema.TRACK_STEPS: 0.2 s)
  in: 10               # input samples (TRACK_IN; the paper's 10)
  out: 10              # output samples (TRACK_OUT; the paper's 10)
  max_nodes: 9         # V: the target + up to 8 others (the log holds the ego's 8 nearest)
  anchor_every: 2      # control steps between consecutive scenes of an episode
  targets: all         # all: the ego and every neighbour with in+out samples; ego: the ego only
  include_failed: false
  # episodes by a hash of their id (train = the rest), over every scenario of the splits
  test_fraction: 0.2
  val_fraction: 0.1
  # our stand-ins for US101 (straight multi-lane road) and Lankershim (arterial junctions);
  # roi: lateral, longitudinal half-widths (m) in the target's frame, the paper's Table 1
  splits:
    highway:
      scenarios: [main_road_merge, overtake, hard_brake, cut_in, speed_limit, ramp_merge, traffic_light]
      roi: [4.0, 70.0]
    intersection:
      scenarios: [intersection, roundabout]
      roi: [15.0, 10.0]
  cache_dir: ${paths.log_dir}/stf_scenes   # extracted scenes (.npz, keyed by dataset + settings)
# training (one model on the train scenes of both splits; scored per split)
fit:
  batch_size: 128          # the paper's
  lr: 5.0e-4               # the paper's model learning rate (Adam)
  gcn_lr: 5.0e-3           # the paper's GCN learning rate (the predictor's `gcn` parameter group)
  schedule: cosine         # cosine (to 0 over the run) | constant
  max_epochs: 10
  max_train_scenes_per_split: null   # a fixed random subset of each split's train scenes (null: all)
  loss_nodes: all          # all: every node's logged future; target: node 0 only
  loss: huber              # huber (smooth L1, quadratic below 1 m or 1 m/s) | mse; per coordinate
  velocity_weight: 0.5     # loss = L(positions, m) + w * L(velocities, m/s)
  gradient_clip_val: 1.0
# Table 2 of the paper: FLOPs and inference time at batch 1 (one thread)
measure:
  warmup: 20
  runs: 200
