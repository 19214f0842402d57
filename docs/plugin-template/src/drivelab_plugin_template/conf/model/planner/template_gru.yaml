# GRU waypoint decoder (plugin drivelab-plugin-template): model/planner=template_gru
name: template_gru
in_dim: ${model.width}
goal_dim: ${data.spec.goal_dim}
ego_dim: ${data.spec.ego_dim}
horizon: ${data.spec.horizon}
hidden: 64
offsets: true  # true: each step predicts the offset from the previous waypoint
dropout: 0.0
