# BYOL-Drive's online encoder E_θ (plugin drivelab-byol; Sec. 4.1.1): front-camera image ->
# ResNet-style features -> depth-distribution lift to a BEV grid -> a diagonal Gaussian per
# cell (μ, σ): tokens [B, H_b*W_b, 2*state_channels]. The experiment (experiment/byol/base)
# sets the sizes per scale and the camera from the dataset's front-camera settings.
name: byol
in_channels: ${data.spec.image_channels}
ego_dim: ${data.spec.ego_dim}
image_size: ${data.spec.image_size}
camera: {fov: 90.0, pitch: 5.0, mount_height: 1.5, mount_x: 0.0}  # the front camera's pinhole
widths: [32, 64]       # channels per stage (ResNet-18: [64, 128, 256, 512])
blocks: [1, 1]         # BasicBlocks per stage (ResNet-18: [2, 2, 2, 2])
stem_stride: 4         # 64 x 64 -> 16 x 16, then /2 per later stage: 8 x 8 features
lift_channels: 32      # C_e, the lifted context channels
depth: [2.0, 50.0, 24] # depth bins along the optical axis: min m, max m, D (paper: D = 64)
grid: [16, 16]         # H_b x W_b state cells (paper: a 128 x 128 BEV at 0.5 m, then convs)
resolution: 2.0        # m per cell
ahead: 32.0            # m from the ego to the grid's far edge (the grid lies ahead: a front camera)
bev_channels: 32
state_channels: 4      # C_s per cell (paper: 1)
min_std: 1.0e-3
