# @package _global_
# Open X-AV Table 2, row "DiffusionLTF" (and, with eval.planner_overrides, the ensembling rows):
# the truncated diffusion head and the LTF head on one backbone.
#   python -m drivelab_oxav.vocab && python -m drivelab.pipeline experiment=oxav/diffusion_ltf
defaults:
  - /experiment/oxav/base
  - override /model/planner: diffusion
  - _self_

task_name: oxav_diffusion_ltf
model:
  planner:
    encoder_layers: ${oxav.sizes.${scale_name}.encoder_layers}
    decoder_layers: ${oxav.sizes.${scale_name}.decoder_layers}
    num_anchors: ${oxav.sizes.${scale_name}.num_anchors}
  losses:
    - name: diffusion          # denoising (Smooth-L1 avg + final) and Eq. 1 classification
      weight: 1.0
      denoise_weight: 1.0
      cls_weight: 1.0
      beta: 1.0                # Smooth-L1 transition (m)
    - name: trajectory_l1      # the shared-backbone LTF head
      key: ltf_waypoints
      weight: 1.0
