# Constant-velocity reference planner (plugin drivelab-basic): keeps lane and speed,
# no parameters; for closed-loop evaluation only (nothing to train).
name: constant_velocity
in_dim: ${model.width}
goal_dim: ${data.spec.goal_dim}
ego_dim: ${data.spec.ego_dim}
horizon: ${data.spec.horizon}
dt: 0.5             # s between waypoints (2 Hz, TEX-Drive Sec. 4.1)
speed_scale: 20.0   # = EGO_SCALE[0]: ego[0] * speed_scale is the speed in m/s
