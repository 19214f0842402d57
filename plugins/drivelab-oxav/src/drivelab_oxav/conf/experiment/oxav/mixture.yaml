# @package _global_
# Open X-AV's two-stage multi-source recipe (Sec. 3.2): DiffusionLTF (+ LTF head) with one
# auxiliary head per source and label (source_heads), pre-trained on batches balanced across
# the chosen sources, then post-trained from that checkpoint with >= 30% target rows per batch.
#   python -m drivelab.pipeline experiment=oxav/mixture oxav.pretrain=percep oxav.post=none
# Sources and their datasets: conf/data/mixture.yaml (docs/multi-source.md).
defaults:
  - /experiment/oxav/diffusion_ltf
  - override /data: mixture
  - _self_

task_name: oxav_mixture
oxav:
  vocab_root: ${data.source.sources.target.root}  # the vocabulary comes from the target
  # Table 3: the sources of pre-training, by name (oxav.pretrain=...; the target is always one:
  # the paper's first row pre-trains on WOD-E2E alone), batches balanced across them
  pretrain: all
  # Table 4: the auxiliary sources whose heads continue in post-training beside the target
  post: none
  sets:
    none: [target]
    synth: [target, synth]
    plan: [target, plan]
    percep: [target, percep]
    synth_plan: [target, synth, plan]
    synth_percep: [target, synth, percep]
    plan_percep: [target, plan, percep]
    all: [target, synth, plan, percep]
  pretrain_sources: ${oxav.sets.${oxav.pretrain}}
  post_sources: ${oxav.sets.${oxav.post}}
  post_target_share: 0.5   # >= 0.3 (the paper's rule); with post_sources [target]: every row
  windows: ${oxav.windows_by_scale.${scale_name}}
  windows_by_scale:        # identical gradient steps for every row (the paper's fairness rule)
    smoke: {pretrain: 256, posttrain: 256}
    small: {pretrain: 19200, posttrain: 9600}    # 300 + 150 steps of 64 (what fits 90 min)
    paper: {pretrain: 8192000, posttrain: 4608000}   # 128k and 72k steps of 64 (Sec. 3)
# the oxav node only feeds the stages' interpolations: a shared pre-training's hash ignores it
stage_inputs: [oxav]
stages:
  pretrain:
    shared: true   # one pre-training per source set and config, reused by every post seed
    overrides:
      seed: 0      # the paper: a single pre-training seed, three post-training seeds
      windows_budget: ${oxav.windows.pretrain}
      data.source.use: ${oxav.pretrain_sources}
      data.source.target_share: null
      data.source.trajectory_sources: all
  posttrain:
    init_from: pretrain
    overrides:
      windows_budget: ${oxav.windows.posttrain}
      data.source.use: ${oxav.post_sources}
      data.source.target_share: ${oxav.post_target_share}
      data.source.trajectory_sources: target   # auxiliary rows train only their heads
model:
  losses:
    - name: diffusion
      weight: 1.0
      denoise_weight: 1.0
      cls_weight: 1.0
      beta: 1.0
    - name: trajectory_l1
      key: ltf_waypoints
      weight: 1.0
    - name: source_heads   # one head per (source, label) the source declares
      sources: ${data.source.sources}
      dim: ${model.width}
      weight: 1.0
eval:
  closed_loop: false   # Tables 3-4 are open-loop (FDE, the trust-region score)
  openloop: true
