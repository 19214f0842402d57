# python -m drivelab.rl [overrides]: reinforcement learning in the suite (docs/rl.md).
# The policy is composed from the same plugin groups as imitation (model=sac: the kinematic
# state encoder, no temporal module, the SAC planner); env= picks the scenarios.
defaults:
  - model: sac
  - env: straight
  - logger: default
  - paths: default
  - hydra: default
  - eval: default
  - controller: pid
  - _self_
  - scale: small
  - rl_scale: ${scale}
  - experiment: null   # last, as lightning-hydra-template: an experiment wins over the scale

task_name: rl
seed: 0
torch_threads: 1   # the optimiser's threads; the env workers are processes of their own
resume: true       # a killed run started again in its run dir resumes from last.ckpt + replay
workers: ${drivelab_cpus:}  # closed-loop evaluation processes
evaluate: true     # after training, drive the policy through eval.scenarios (null: env's)
eval:
  references: false       # the RL reports compare policies; `make sac-study` adds references
  reference_planner: null # (imitation's constant-velocity row reads the imitation data spec)
rl:
  env_steps: 20000        # transitions collected: the budget (rl_scale sets it per scale)
  time_budget_s: null     # seconds of training (resumes included) that end the run first
  replay_priority: 0.0    # sequence replays: batch fraction ending on a terminal step
  num_envs: 2             # environments stepped together (worker processes: 1.8x on 2 cores)
  asynchronous: true      # false: all envs in this process (no overlap with the updates)
  learning_starts: 1000   # uniform random actions before the first update
  updates_per_step: 1.0   # gradient updates per collected transition (SB3's train_freq=1)
  buffer_size: 100000     # STF-SAC: experience pool 1e5
  steps_per_epoch: 500    # vector steps per epoch: last.ckpt and replay.pt are saved after each
  window: 20              # episodes in the progress bar's running means
  save_replay: true       # false: a resumed run starts with an empty replay (smaller files)
  predictor: null         # {ckpt: PATH}: a drivelab.predictors checkpoint (make stf-predictor)
                          # whose forecasts become the state's `predictions`
trainer:
  _target_: lightning.Trainer
  accelerator: cpu
  devices: 1
  max_epochs: -1          # drivelab.rl sets it from rl.env_steps
  log_every_n_steps: 10
  enable_model_summary: false
  num_sanity_val_steps: 0
  limit_val_batches: 0
  deterministic: warn
  precision: 32-true  # bf16-mixed: autocast to bfloat16 (CPU and GPU); 16-mixed: float16 + loss scaling (GPU)
callbacks:
  last:  # last.ckpt at every epoch end (a killed run resumes from it)
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: last
    monitor: null
    save_top_k: 1
    save_on_train_epoch_end: true
    enable_version_counter: false
    auto_insert_metric_name: false
  progress:  # at most 4 updates a second (conf/callbacks/default.yaml says why)
    _target_: drivelab.training.progress.RichProgressBar
    refresh_rate: 4
