# Shorter gaps: less room between the ego and what it must react to, in every scenario of
# the default suite with a gap or distance key (python -m drivelab.robustness
# shifts=[short_gaps]); roundabout has none. Each key is a highway-env default_config() key
# of the scenario, applied through eval.env_overrides; the comment gives its default.
description: shorter gaps (closer leaders, mergers, cutters and stop lines)
env_overrides:
  ramp_merge:
    lane1_gap: [8.0, 25.0]          # m, bumper gaps in the lane to merge into (default [12, 45])
  main_road_merge:
    merge_gap: [4.0, 12.0]          # m, the merger's bumper gap ahead of the ego (default [8, 20])
  overtake:
    leader_distance: [50.0, 70.0]   # m, centre distance to the slow or stopped leader
                                    # (default [60, 95]; 40 m stops the ego from 20 m/s)
  hard_brake:
    leader_distance: [18.0, 26.0]   # m, centre distance to the braking leader (default [24, 36])
  cut_in:
    cut_gap: [2.0, 7.0]             # m, bumper gap the cutter cuts in at (default [4, 12])
  intersection:
    challenger_jitter: 0.3          # s, +- around the ego's arrival at which the crossing NPC
                                    # arrives: a shorter time gap (default 0.6)
  traffic_light:
    light_distance: [35.0, 65.0]    # m, start to stop line: less room to stop (default [50, 90])
  speed_limit:
    approach_length: [100.0, 130.0] # m of road before the lower-limit zone: less room to
                                    # slow down (default [140, 180])
