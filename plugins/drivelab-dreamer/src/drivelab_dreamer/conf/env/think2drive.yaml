# Think2Drive's RL environment (docs/think2drive-env.md) on the five straight-road scenarios:
# the BEV masks with T dynamic history frames and the ego history (state), Eq. 8's reward.
scenarios: [main_road_merge, overtake, hard_brake, cut_in, speed_limit]
action_repeat: 2     # 5 Hz decisions at drivelab's 10 Hz
neighbours: 8
env_overrides: {}
state:
  bev:
    size: ${oc.select:dreamer.bev_size,32}        # pixels (4 * 2^k for the CNN); rl_scale's dreamer node
    resolution: ${oc.select:dreamer.bev_resolution,2.0}  # m / px (small: 48 m ahead, 16 m behind, +-32 m to the sides)
    ahead: 48.0
    history: 4         # T: dynamic frames (now and the 3 previous decisions)
    previous: 4        # ego speeds and actions of the last decisions
reward:
  kind: think2drive    # Eq. 8 (drivelab.rewards plugin of drivelab-dreamer); `scenario`: the scenario's own reward
scenario_sampling: balanced  # Think2Drive's scenario-sampling brick (`uniform`: without it)
