# Think2Drive's RL environment on the default nine-scenario suite (the paper scale's target):
# env=think2drive (its state, reward and scenario sampling) with every suite scenario.
defaults:
  - think2drive
  - _self_

scenarios: [main_road_merge, ramp_merge, overtake, hard_brake, cut_in, intersection, roundabout, traffic_light, speed_limit]
