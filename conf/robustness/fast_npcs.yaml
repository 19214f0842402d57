# Faster NPCs: the scenarios of the default suite with an NPC-speed key drive their NPCs
# faster (python -m drivelab.robustness shifts=[fast_npcs]). hard_brake, intersection,
# roundabout, traffic_light and speed_limit set their NPC speeds in code (relative to the
# ego, or fixed), so this shift leaves them as they are. Each key is a highway-env
# default_config() key of the scenario, applied through eval.env_overrides; the comment gives
# its default.
description: faster NPCs (higher NPC speeds where a scenario has a key for them)
env_overrides:
  ramp_merge:
    lane1_speed: [23.0, 28.0]   # m/s, the lane the ego merges into (default [19, 24])
    lane0_speed: [26.0, 30.0]   # m/s, the far main lane (default [22, 28]; 30 is the limit)
  main_road_merge:
    merge_slower: [0.5, 3.0]    # m/s the ramp car drives below the ego: it merges in at
                                # nearly the ego's speed (default [3, 7])
  overtake:
    left_speed: [25.0, 30.0]    # m/s, the overtaking lane's traffic (default [20, 25])
  cut_in:
    cut_speed_gain: [3.0, 6.0]  # m/s the cutter starts above the ego (default [1, 3])
