# Think2Drive's planner (model=dreamer): the BEV + vector encoder (drivelab_dreamer.encoder)
# -> no temporal module (the RSSM is the memory) -> the DreamerV3 world model and its
# actor-critic (drivelab_dreamer.planner). Needs the env's BEV state (env=think2drive).
defaults:
  - encoder: dreamer_bev
  - temporal: none
  - planner: dreamer
  - _self_

compile: false  # true: torch.compile the policy's networks (drivelab.compiling)

# e_t's width: the CNN's 4x4 map (multiplier * 2^(stages-1) channels, stages = log2(size/4))
# plus the vector stack's units
embed_width: ${drivelab_calc:'${model.encoder.multiplier} * 2 ** (${model.encoder.stages} - 1) * 16 + ${model.encoder.units}'}
temporal:
  dim: ${model.embed_width}
