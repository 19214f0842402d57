# Expert driving collected from the highway-env scenario suite (`make collect`), served as
# training windows from one HDF5 shard per episode (drivelab.data.episodes).
# Its schema (drivelab.config.schema.ExpertDataSchema) holds each key's type, range and the
# defaults every data option shares (_target_, seed, the spec widths): a wrong type or value
# fails before any work.
defaults:
  - /drivelab_schema/data_expert@_here_
  - _self_
batch_size: 64   # windows per batch (both batchings; the lr follows: model.optimizer.lr_scaling)
num_workers: 2   # HDF5 reads in worker processes (one file handle set per worker)
# chunks: contiguous pieces of episodes, every frame encoded once, the windows inside them
# (drivelab.data.chunks; the same windows and labels); windows: each window with its own
# K1 + 1 frames
batching: chunks
chunks:
  length: null   # windows per chunk at most (null: min(64, data.batch_size)); a chunk is one
                 # phase t mod step of one episode, cut at this length
  step: null     # control steps between a chunk's frames (null: data.spec.stride)
# one dataset per scale (they differ in image size); `data.root=DIR` to use another
root: ${paths.data_dir}/expert-${scale_name}
source:
  _target_: drivelab.data.episodes.EpisodeSource
  root: ${..root}
  spec: ${..spec}
  include_failed: false   # failed expert episodes stay on disk, flagged, out of training
  skip_perturbed: true    # no window whose label horizon holds collection noise (sim/noise.py)
  verify: size            # size | sha256 (reads every byte) | none
  max_episodes: null      # per split, a stable subset (int or {train: n, val: m})
  train_windows: null     # at most this many windows per split (scale files set these)
  val_windows: null
  window_stride: 1        # a window at every `window_stride`-th step
  full_horizon: true      # only steps whose 4 waypoints lie inside the episode
  bev: false              # also serve the 6-channel BEV (privileged input)
