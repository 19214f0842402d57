# @package _global_
# What every BYOL-Drive experiment shares (plugin drivelab-byol; docs/results-byol.md): the
# front camera (data.spec.sensor=front, its own dataset), chunk batches of consecutive 2 Hz
# frames with BEV labels, no ego measurement as model input (Sec. 5.2's causal confusion;
# data.spec.ego_inputs=[speed] turns speed back on), the world model and a policy MLP on
# concat[s_t, h_t] and the route. Rows (experiment/byol/*) choose the losses.
defaults:
  - override /data: expert_front     # data/expert-<scale>-front, data.spec.sensor=front
  - override /collect: front         # collection records the front camera too
  - override /model/encoder: byol
  - override /model/temporal: byol
  - _self_

# sizes per scale (what `small` shrinks; paper: ResNet-18, a 128 x 128 BEV, D = 64 depth bins)
byol:
  sizes:
    smoke: {widths: [8, 16], blocks: [1, 1], lift: 8, bev: 8, depth_bins: 8, grid: [8, 8], resolution: 4.0, state: 2, token: 4, hidden: 32, context: 160}
    small: {widths: [24, 48], blocks: [1, 1], lift: 24, bev: 24, depth_bins: 24, grid: [16, 16], resolution: 2.0, state: 4, token: 8, hidden: 256, context: 1280}
    paper: {widths: [64, 128, 256], blocks: [2, 2, 2], lift: 64, bev: 64, depth_bins: 64, grid: [16, 16], resolution: 2.0, state: 4, token: 8, hidden: 512, context: 1536}

data:
  batching: chunks
  chunks:
    length: 16     # windows per chunk; the K1 * stride steps before its first one warm h_t up
    step: null     # = stride: frames 0.5 s apart (the world model's frame rate; paper: 5 Hz)
  spec:
    history: 4     # K1: the warm-up frames before a chunk's first window (2 s)
    stride: 5
    ego_inputs: [] # no speed or other ego measurement (Sec. 5.2); [speed] to add it
  source:
    bev: true      # L_BeV's labels
model:
  # the encoder learns from the windows' frames only; the chunks' other frames (warm-up, the
  # steps whose labels hold collection noise: ~2 of every 3 frames) advance h_t without its
  # gradient (drivelab.model.DrivingModel.forward_recurrent)
  history_grad: false
  encoder:
    camera: ${collect.front}   # the lift's pinhole is the dataset's camera (checked at training)
    widths: ${byol.sizes.${scale_name}.widths}
    blocks: ${byol.sizes.${scale_name}.blocks}
    lift_channels: ${byol.sizes.${scale_name}.lift}
    bev_channels: ${byol.sizes.${scale_name}.bev}
    depth: [2.0, 50.0, "${byol.sizes.${scale_name}.depth_bins}"]
    grid: ${byol.sizes.${scale_name}.grid}
    resolution: ${byol.sizes.${scale_name}.resolution}
    state_channels: ${byol.sizes.${scale_name}.state}
  temporal:
    in_dim: ${byol.sizes.${scale_name}.token}   # 2 C_s: (μ, σ) per cell
    hidden: ${byol.sizes.${scale_name}.hidden}
    embed: ${byol.sizes.${scale_name}.hidden}
    predictor_hidden: ${byol.sizes.${scale_name}.hidden}
  planner:   # π_ψ(concat[s_t, h_t], route): one context token of C_s*H_b*W_b + D_h numbers
    in_dim: ${byol.sizes.${scale_name}.context}
    pool: mean
  optimizer:
    lr: 5.0e-4
eval:
  plan_every: 5    # plans at 2 Hz, on the frames the state advances on
