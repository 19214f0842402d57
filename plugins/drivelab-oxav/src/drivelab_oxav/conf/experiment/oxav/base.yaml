# @package _global_
# Shared by the Open X-AV experiments (plugin drivelab-oxav): LTF encoder, no temporal module
# (Open X-AV's models read the current frame and status), sizes per scale (oxav.sizes).
defaults:
  - override /model/encoder: ltf
  - override /model/temporal: none
  - _self_

oxav:
  vocab_root: ${oc.select:data.root,null}  # the dataset the vocabulary comes from (the target)
  vocab_method: fps
  # what `small` shrinks (the paper: d 256, 2-layer trajectory encoder, 6-layer decoder)
  sizes:
    smoke: {encoder_layers: 1, decoder_layers: 1, fusion_layers: 1, num_anchors: 10}
    small: {encoder_layers: 1, decoder_layers: 2, fusion_layers: 2, num_anchors: 20}
    paper: {encoder_layers: 2, decoder_layers: 6, fusion_layers: 2, num_anchors: 20}
model:
  encoder:
    fusion_layers: ${oxav.sizes.${scale_name}.fusion_layers}
  planner:
    token_grid: ${model.encoder.bev_grid}
  optimizer:
    lr: 5.0e-4
