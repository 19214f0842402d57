# Latent TransFuser encoder (plugin drivelab-oxav; Open X-AV Sec. 2.3): image ResNet tokens and
# learned BEV latents (the constant that replaces TransFuser's LiDAR branch), fused by joint
# self-attention -> bev_grid^2 BEV tokens [B,N,d].
name: ltf
in_channels: ${data.spec.image_channels}
ego_dim: ${data.spec.ego_dim}
out_dim: ${model.width}
widths: [16, 32, 64]   # channels per ResNet stage (the paper: ResNet34 image branch)
blocks: [1, 1, 1]      # BasicBlocks per stage (ResNet34: [3, 4, 6, 3])
stem_stride: 2
image_grid: 4          # image tokens: image_grid^2 (adaptive average pooling)
bev_grid: 4            # BEV latent queries: bev_grid^2 (the LiDAR branch's grid)
heads: 4
fusion_layers: 2       # joint self-attention layers over [image; BEV] (TransFuser's GPT fusion)
mlp_ratio: 2.0
dropout: 0.0
norm: group            # group | batch
norm_groups: 8
