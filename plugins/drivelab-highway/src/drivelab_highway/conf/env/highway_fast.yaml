# highway-env's own highway-fast-v0 (3 lanes, 20 IDM/MOBIL cars, 30 s) with drivelab's
# scenario contract: finish 500 m down the road without collision (drivelab_highway.env).
#   python -m drivelab.rl env=highway_fast      (make rl ENV=highway_fast)
#   python -m bench.sac --env highway_fast      (SB3's side trains on stock highway-fast-v0)
scenarios: [highway_fast]
action_repeat: 2     # 5 Hz decisions at drivelab's 10 Hz
neighbours: 8        # M: neighbour rows of the state (the nearest in the region of interest)
env_overrides: {}    # {highway_fast: {highway-env key: value}}, as eval.env_overrides
