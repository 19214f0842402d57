# LTF's deterministic waypoint decoder (plugin drivelab-oxav; Open X-AV Sec. 2.3, navsim's
# TransFuser TrajectoryHead): BEV tokens + status tokens (command, goal, speed) -> one query
# through a transformer decoder -> MLP -> H waypoints. Train with trajectory_l1.
name: ltf
in_dim: ${model.width}
goal_dim: ${data.spec.goal_dim}
ego_dim: ${data.spec.ego_dim}
horizon: ${data.spec.horizon}
token_grid: null       # the encoder's bev_grid: a position embedding per BEV token
heads: 4
layers: 2
mlp_ratio: 2.0
dropout: 0.0
scale: 10.0            # metres per output unit
past_states: 0         # Table 5 row 5: P > 0 adds past positions and past speeds (the P most
                       # recent 2 Hz past states, up to 4) as two status tokens; Tables 2-4: 0
