# @package _global_
# Think2Drive (docs/think2drive.md): the Dreamer planner on the BEV state with Eq. 8's reward,
# on the five straight-road scenarios; sizes and budgets per scale (rl_scale's `dreamer:`).
#   python -m drivelab.rl experiment=think2drive/dreamer [scale=smoke|small|paper]
defaults:
  - override /model: dreamer
  - override /env: think2drive

task_name: think2drive
rl:
  env_steps: ${dreamer.env_steps}
  time_budget_s: ${dreamer.time_budget_s}
  learning_starts: ${dreamer.learning_starts}
  updates_per_step: ${dreamer.updates_per_step}
  buffer_size: ${dreamer.buffer_size}
  steps_per_epoch: ${dreamer.steps_per_epoch}
  replay_priority: ${dreamer.replay_priority}
model:
  encoder:
    multiplier: ${dreamer.multiplier}
    units: ${dreamer.units}
  planner:
    deter: ${dreamer.deter}
    stoch: ${dreamer.stoch}
    classes: ${dreamer.classes}
    rssm_hidden: ${dreamer.units}
    units: ${dreamer.units}
    layers: ${dreamer.layers}
    batch_size: ${dreamer.batch_size}
    sequence_length: ${dreamer.sequence_length}
    model_lr: ${dreamer.model_lr}
    actor_lr: ${dreamer.actor_lr}
    critic_lr: ${dreamer.critic_lr}
    reset_every: ${dreamer.reset_every}
    reset_parts: ${dreamer.reset_parts}
