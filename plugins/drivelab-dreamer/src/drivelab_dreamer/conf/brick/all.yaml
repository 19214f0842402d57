# @package _global_
# Every Think2Drive brick on (sweeps/think2drive_bricks.yaml): termination-priority replay
# (rl.replay_priority), resetting (the actor every dreamer.bricks_reset_every gradient
# steps), the steering cost (env.reward.alpha_steer) and balanced scenario sampling.
model:
  planner:
    reset_every: ${dreamer.bricks_reset_every}
