# Closed-loop evaluation (python -m drivelab.evaluate, and the last step of make train).
scenarios: null            # null: the whole suite
episodes_per_scenario: 5
first_seed: 100000         # never overlaps the training seeds
gifs_per_scenario: 1
references: true           # make train's reference rows (expert, oracle, constant velocity); sweeps: false
plan_every: 5              # control steps between planner calls: 5 = TEX-Drive's 2 Hz
                           # (1: plan every 10 Hz step); held in between (drivelab.agent)
batch_envs: 8              # episodes one worker drives in lockstep; a model agent encodes and
                           # plans for all of them in one call (drivelab.eval.rollout);
                           # 1: one episode at a time. Same episodes up to float rounding.
reference_planner:         # the constant-velocity reference row
  name: constant_velocity
  in_dim: ${model.width}
  goal_dim: ${data.spec.goal_dim}
  ego_dim: ${data.spec.ego_dim}
  horizon: ${data.spec.horizon}
