# Small CNN over the top-down image + ego MLP (plugin drivelab-basic).
name: cnn
in_channels: ${data.spec.image_channels}
ego_dim: ${data.spec.ego_dim}
out_dim: ${model.width}
channels: [16, 32, 64]
token_grid: 4  # N = token_grid^2 spatial tokens + 1 ego token
