# Closed-loop evaluation (python -m drivelab.evaluate, and the last step of make train).
defaults:  # the typed schema (drivelab.config.schema): a wrong type fails before any work
  - /drivelab_schema/eval@_here_
  - _self_
scenarios: null            # null: the whole suite
episodes_per_scenario: 5
first_seed: 100000         # never overlaps the training seeds
gifs_per_scenario: 1
references: [expert, constant_velocity]  # make train's reference rows; + oracle (the waypoint
                           # oracle: the PID's ceiling, ~11x a simulator step per step, measured in
                           # docs/closed-loop.md), true = all three; sweeps: false
plan_every: 5              # control steps between planner calls: 5 = TEX-Drive's 2 Hz
                           # (1: plan every 10 Hz step); held in between (drivelab.eval.agent)
batch_envs: 8              # episodes one worker drives in lockstep; a model agent encodes and
                           # plans for all of them in one call (drivelab.eval.rollout);
                           # 1: one episode at a time. Same episodes up to float rounding.
env_overrides: {}          # evaluation only (collection never reads it): highway-env config
                           # keys of a scenario's default_config(), by scenario short name, e.g.
                           #   python -m drivelab.evaluate agent=expert \
                           #     eval.env_overrides.cut_in.cut_gap=[2.0,6.0] \
                           #     eval.env_overrides.traffic_light.vehicles_count=10
                           # (keys: src/drivelab/sim/scenarios/*.py default_config; a range
                           # [lo, hi] stays a list of 2; drivelab's commands pass this plain
                           # form to Hydra as ++eval.env_overrides..., drivelab.config.cli). An unknown scenario
                           # or key exits 2 naming the valid ones; eval.json records the
                           # overrides (env_overrides). highway-env keys a scenario inherits
                           # but does not read (vehicles_density) change nothing.
closed_loop: true          # make train / sweeps: drive the suite after training
openloop: false            # also score the val split open-loop (drivelab.commands.openloop: FDE, the
                           # trust-region score), into result.json's `openloop`
variants: {}               # name -> planner_overrides: the same checkpoint scored once more per
                           # entry, into result.json variants.<name> (sweeps/oxav_table2.yaml)
planner_overrides: {}      # inference-time arguments of a checkpoint's planner (its set_inference),
                           # e.g. the diffusion planner's eval.planner_overrides.proposals=10
                           # eval.planner_overrides.ltf_blend=0.5 (Open X-AV Table 2: one
                           # checkpoint, several ensembling rows); an unknown key exits 2
reference_planner:         # the constant-velocity reference row
  name: constant_velocity
  in_dim: ${model.width}
  goal_dim: ${data.spec.goal_dim}
  ego_dim: ${data.spec.ego_dim}
  horizon: ${data.spec.horizon}
