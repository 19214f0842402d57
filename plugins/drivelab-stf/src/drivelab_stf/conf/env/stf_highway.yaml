# STF-SAC's straight highway section: 5 lanes of 3.6 m, traffic at 13.4 m/s on average, region
# of interest ±4 m lateral x ±70 m longitudinal (drivelab_stf.scenarios, docs/rl.md).
scenarios: [stf_highway]
action_repeat: 2     # 5 Hz decisions at drivelab's 10 Hz
neighbours: 8
env_overrides: {}
