# STF-SAC's decision model (model=sac): the kinematic state encoder -> no temporal module ->
# SAC. Defaults are the paper's table (conf/model/planner/sac.yaml); rl.predictor adds the
# neighbours' predicted trajectories to the state (model.encoder.predictions=true).
defaults:
  - encoder: kinematics
  - temporal: none
  - planner: sac
  - _self_

compile: false  # true: torch.compile the policy's networks (drivelab.compiling)

# d: the state token's width (drivelab_stf.state: 5 per neighbour row, + 2 per predicted
# position with predictions, or encoder.hidden when > 0)
state_width: ${drivelab_calc:'${model.encoder.hidden} if ${model.encoder.hidden} > 0 else ${model.encoder.neighbours} * (5 + 2 * ${model.encoder.out_steps} * ${model.encoder.predictions})'}
temporal:
  dim: ${model.state_width}
