# Think2Drive's input encoder (drivelab_dreamer.encoder): strided 4x4 convolutions over the
# BEV masks down to 4x4 (Table 7), a dense stack over the ego history, ego and goal vectors.
name: dreamer_bev
# the env's state (env.state.bev); an env without one gets the defaults, and drivelab.rl then
# refuses the policy by name (its encoder reads fields that env lacks)
channels: ${drivelab_calc:'4 + 2 * ${oc.select:env.state.bev.history,4}'}  # static 4 + (vehicles, signal) x T
size: ${oc.select:env.state.bev.size,32}
previous: ${oc.select:env.state.bev.previous,4}
stages: ${drivelab_calc:'1 if ${model.encoder.size} <= 8 else 2 if ${model.encoder.size} <= 16 else 3 if ${model.encoder.size} <= 32 else 4 if ${model.encoder.size} <= 64 else 5'}
multiplier: 16
units: 128
layers: 1
