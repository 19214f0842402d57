# Example study: learning rate x seed, one training job per point, in parallel processes.
#   make sweep SWEEP=example SCALE=smoke
#   python -m drivelab.train --config-dir sweeps --config-name example scale=smoke
# Each job writes <sweep dir>/<job num>/metrics.json; a failed job writes status.json
# (failed) and the others still finish. On a cluster: hydra/launcher=slurm (docs/scaling.md).
defaults:
  - train
  - base/multirun  # what the studies share (sweeps/base/multirun.yaml)
  - override data: synthetic  # the mechanism on test data: no dataset needed
  - _self_

task_name: sweep_example

hydra:
  sweeper:
    params:
      model.optimizer.lr: 1.0e-3,3.0e-3
      seed: 0,1
