# Closed-loop evaluation (python -m drivelab.evaluate, and the last step of make train).
scenarios: null            # null: the whole suite
episodes_per_scenario: 5
first_seed: 100000         # never overlaps the training seeds
gifs_per_scenario: 1
plan_every: 1              # control steps between planner calls (1: every 10 Hz step)
reference_planner:         # the constant-velocity reference row
  name: constant_velocity
  in_dim: ${model.width}
  goal_dim: ${data.spec.goal_dim}
  ego_dim: ${data.spec.ego_dim}
  horizon: ${data.spec.horizon}
