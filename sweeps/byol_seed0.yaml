# BYOL-Drive's seed-0 failure (issue 25; docs/results-byol.md "What fails at seed 0"): Base and
# +BeV with the encoder's draw (seed) and the batch order (data.seed, which defaults to seed)
# decoupled, one job per (row, seed, data.seed), each = train + closed-loop evaluation.
#   make byol-seed0 SCALE=small      # front-camera collection, the sweep, the report
# The jobs are byol_table4's (same rows, budget and launcher) with data.seed swept; the
# committed table's jobs ran through sweeps/byol_table4.yaml with `data.seed=...` added.
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - optional budget/byol_table4: ${scale}  # byol_table4's per-scale budget
  - _self_

task_name: byol_table4  # byol_table4's jobs exactly (the task name is in their config)

hydra:
  sweep:
    dir: ${oc.env:DRIVELAB_ROOT,.}/outputs/sweeps/byol_seed0-${scale_name}
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}-data_${data.seed}
  sweeper:
    params:
      experiment: byol_table4/base,byol_table4/bev
      seed: 0,1
      data.seed: 0,1

# Read by `python -m drivelab.report` only (the jobs ignore it).
report:
  runs: outputs/sweeps/byol_seed0-{scale}
  command: make byol-seed0 SCALE={scale}
  tables:
    seed0:
      kind: ablation
      title: "BYOL-Drive, seed 0 decoupled: one job per row, training seed (the encoder's draw) and data seed (the batch order); DS, off-road episodes %, route completion %, validation ADE"
      out: results/byol_seed0
      label_columns: [row, training_seed, data_seed]
      metrics:
        - {column: off_road, path: overall.off_road_rate, scale: 100.0}
        - {column: rc, path: overall.route_completion, scale: 100.0}
        - {column: val_ade_cm, path: val.val/ade, scale: 100.0}
      rows:
        - {experiment: byol_table4/base, select: {seed: 0, data.seed: 0}, row: Base, training_seed: 0, data_seed: 0}
        - {experiment: byol_table4/base, select: {seed: 0, data.seed: 1}, row: Base, training_seed: 0, data_seed: 1}
        - {experiment: byol_table4/base, select: {seed: 1, data.seed: 0}, row: Base, training_seed: 1, data_seed: 0}
        - {experiment: byol_table4/base, select: {seed: 1, data.seed: 1}, row: Base, training_seed: 1, data_seed: 1}
        - {experiment: byol_table4/bev, select: {seed: 0, data.seed: 0}, row: +BeV, training_seed: 0, data_seed: 0}
        - {experiment: byol_table4/bev, select: {seed: 0, data.seed: 1}, row: +BeV, training_seed: 0, data_seed: 1}
        - {experiment: byol_table4/bev, select: {seed: 1, data.seed: 0}, row: +BeV, training_seed: 1, data_seed: 0}
        - {experiment: byol_table4/bev, select: {seed: 1, data.seed: 1}, row: +BeV, training_seed: 1, data_seed: 1}
