# Waypoint regression head (plugin drivelab-basic).
name: mlp
in_dim: ${model.width}
goal_dim: ${data.spec.goal_dim}
ego_dim: ${data.spec.ego_dim}
horizon: ${data.spec.horizon}
hidden: 256
layers: 2
pool: attention  # attention | mean
heads: 4
step_scale: 5.0   # metres per output unit
cumulative: true  # predict per-step displacements and sum them
