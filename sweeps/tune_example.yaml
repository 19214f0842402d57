# Hyper-parameter search with Optuna (pip install -e ".[tune]"): each trial trains one model
# and returns its final validation metric (`objective`, drivelab.commands.train); the TPE sampler
# picks the next trials from the finished ones. The best trial's values and metric land in
# <sweep dir>/optimization_results.yaml (best_params, best_value); each trial's run dir
# <sweep dir>/<trial>/ holds its full config (.hydra/config.yaml) and metrics.json.
#   make sweep SWEEP=tune_example SCALE=smoke
#   python -m drivelab.train --config-dir sweeps --config-name tune_example scale=smoke
# Any model, any data: experiment=tex_drive data=expert; any val/* metric of metrics.json:
# objective=val/ade; more trials: hydra.sweeper.n_trials=40. On a cluster add a launcher
# (hydra/launcher=slurm): each batch of n_jobs trials is submitted together.
defaults:
  - train
  - base/multirun  # what the studies share (sweeps/base/multirun.yaml)
  - override data: synthetic  # the mechanism on test data: no dataset needed
  - override hydra/sweeper: optuna
  - override hydra/sweeper/sampler: tpe
  - _self_

task_name: tune_example
objective: val/loss  # what the trials return (drivelab.commands.train.objective)

hydra:
  sweeper:
    direction: minimize   # maximize for a score
    n_trials: 6
    n_jobs: ${drivelab_cpus:}  # trials per batch, run side by side by the launcher
    sampler:
      seed: 0             # the same trials on every run of the search
      n_startup_trials: 3 # random trials before TPE models the finished ones
    params:               # Optuna's search space (hydra-optuna-sweeper syntax); keys every model has
      model.optimizer.lr: tag(log, interval(3.0e-4, 1.0e-2))
      model.optimizer.weight_decay: tag(log, interval(1.0e-6, 1.0e-2))
