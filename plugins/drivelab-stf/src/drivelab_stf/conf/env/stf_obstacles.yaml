# STF-SAC's obstacle-vehicle setups (its third table): obstacles at A, C / A, C, D / A, B, C, D
# on the highway, one setup drawn per episode; the evaluator reports each setup on its own.
scenarios: [stf_obstacles_ac, stf_obstacles_acd, stf_obstacles_abcd]
action_repeat: 2
neighbours: 8
env_overrides: {}
