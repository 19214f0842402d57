# STF-SAC's arterial-road intersection: 8 lanes on the vertical road, 6 on the horizontal one,
# 3 m lanes, 7.23 m/s on average, region of interest ±15 m x ±10 m.
scenarios: [stf_intersection]
action_repeat: 2
neighbours: 8
env_overrides: {}
