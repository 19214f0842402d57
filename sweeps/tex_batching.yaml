# Window batches against chunk batches (drivelab.data.chunks) on TEX-Drive (KTP + E-MoE): the
# same windows_budget per row, 3 seeds, validation ADE and the closed loop. windows_b32 against
# chunks_b32 is the equal-steps comparison (what correlated windows in a batch cost); the
# chunk rows against each other are the learning rate against batch size (sqrt scaling,
# model.optimizer.lr_scaling) at an equal number of windows seen.
#   make sweep-batching SCALE=small   # = the two commands below
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_batching scale=small
#   python -m drivelab.report sweeps/tex_batching.yaml --scale small
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - _self_

task_name: tex_batching

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}
  sweeper:
    params:
      experiment: >-
        tex_batching/windows_b32,tex_batching/chunks_b32,tex_batching/chunks_b64,tex_batching/chunks_b64_len8,tex_batching/chunks_b128,tex_batching/chunks_b256
      seed: 0,1,2

report:
  runs: outputs/sweeps/tex_batching-{scale}
  command: make sweep-batching SCALE={scale}
  tables:
    batching:
      kind: ablation
      title: "Window vs chunk batches, TEX-Drive (KTP + E-MoE), equal windows seen: closed loop, validation ADE (cm), training time (min)"
      out: results/tex_batching
      label_columns: [batching, batch, chunk_length]
      reference: {experiment: tex_batching/chunks_b64}
      bootstrap: {resamples: 10000, seed: 0}
      metrics:
        - {column: val_ade_cm, path: val.val/ade, scale: 100}  # validation ADE in cm
        - {column: frames_per_window, path: val.val/frames_per_window}
        - {column: train_min, path: train_wall_time_s, scale: 0.016666667}
        - {column: windows_per_s, path: train.train_windows_per_s}
      rows:
        - {experiment: tex_batching/windows_b32, batching: windows, batch: 32, chunk_length: "-", label: "windows, 32"}
        - {experiment: tex_batching/chunks_b32, batching: chunks, batch: 32, chunk_length: 32, label: "chunks, 32"}
        - {experiment: tex_batching/chunks_b64, batching: chunks, batch: 64, chunk_length: 64, label: "chunks, 64"}
        - {experiment: tex_batching/chunks_b64_len8, batching: chunks, batch: 64, chunk_length: 8, label: "chunks, 64, length 8"}
        - {experiment: tex_batching/chunks_b128, batching: chunks, batch: 128, chunk_length: 64, label: "chunks, 128"}
        - {experiment: tex_batching/chunks_b256, batching: chunks, batch: 256, chunk_length: 64, label: "chunks, 256"}
