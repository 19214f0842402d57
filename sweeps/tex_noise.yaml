# Collection noise against the chunk path and the closed loop: how often the collector perturbs
# the expert (collect.noise.start_prob; drivelab.sim.noise) decides how many steps have a clean
# 2 s label horizon, so the training windows per episode, the frames a chunk batch encodes per
# window, and the recovery examples. TEX-Drive (KTP + E-MoE), the same windows_budget, 3 seeds.
#   make sweep-noise SCALE=small     # collects one dataset per noise level, then:
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_noise scale=small
#   python -m drivelab.report sweeps/tex_noise.yaml --scale small
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - override experiment: tex_drive
  - _self_

task_name: tex_noise
data:
  root: ${paths.data_dir}/expert-${scale_name}-noise${collect.noise.start_prob}

hydra:
  sweep:
    subdir: noise_${collect.noise.start_prob}/seed_${seed}
  sweeper:
    params:
      collect.noise.start_prob: 0.06,0.02,0.015
      seed: 0,1,2

report:
  runs: outputs/sweeps/tex_noise-{scale}
  command: make sweep-noise SCALE={scale}
  tables:
    noise:
      kind: ablation
      title: "Collection noise (start_prob per step): closed loop and training data (KTP + E-MoE; mean ± std [95% CI] over seeds)"
      out: results/tex_noise
      label_columns: [start_prob]
      reference: {select: {collect.noise.start_prob: "0.06"}}  # the default collection noise
      bootstrap: {resamples: 10000, seed: 0}
      metrics:
        - {column: val_ade_cm, path: val.val/ade, scale: 100}  # validation ADE in cm
        - {column: frames_per_window, path: val.val/frames_per_window}
        - {column: train_windows_per_epoch, path: train.train_windows_per_epoch}
        - {column: train_min, path: train_wall_time_s, scale: 0.016666667}
      rows:
        - {select: {collect.noise.start_prob: "0.06"}, start_prob: "0.06", label: "noise 0.06"}
        - {select: {collect.noise.start_prob: "0.02"}, start_prob: "0.02", label: "noise 0.02"}
        - {select: {collect.noise.start_prob: "0.015"}, start_prob: "0.015", label: "noise 0.015"}
