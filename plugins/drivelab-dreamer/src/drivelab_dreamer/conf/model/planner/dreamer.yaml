# DreamerV3 as Think2Drive uses it (drivelab_dreamer.planner). Defaults: DreamerV3's 2023
# config (loss scales, optimisers, horizon 15, γ = 1 - 1/333, λ 0.95), sizes set per scale by
# rl_scale's `dreamer:` node (experiment=think2drive).
name: dreamer
in_dim: ${model.embed_width}
goal_dim: 5          # drivelab.schema.GOAL_DIM
ego_dim: 5           # drivelab.schema.EGO_DIM
actions: null        # null: drivelab_dreamer.actions.DEFAULT_TABLE (30 [acc, steer] pairs)
deter: 256           # GRU units (h)
stoch: 16            # G latent variables ...
classes: 16          # ... of K classes each (z)
rssm_hidden: 128     # the RSSM's dense layers
units: 128           # heads, actor and critic
layers: 1
imagination_horizon: 15
gamma: 0.997         # 1 - 1/333
lam: 0.95
free_bits: 1.0
beta_pred: 1.0
beta_dyn: 0.5
beta_rep: 0.1
reward_scale: 1.0    # the Think2Drive reproduction's CARLA config: 10
entropy: 3.0e-4
slow_critic_rate: 0.02
slow_reg: 1.0
unimix: 0.01
num_bins: 255
return_decay: 0.99
model_lr: 1.0e-4
actor_lr: 3.0e-5
critic_lr: 3.0e-5
model_eps: 1.0e-8
ac_eps: 1.0e-5
model_clip: 1000.0
ac_clip: 100.0
batch_size: 16
sequence_length: 64
reset_every: 0       # gradient steps between resets of reset_parts (Think2Drive's brick; 0: off)
reset_parts: [actor, critic]
