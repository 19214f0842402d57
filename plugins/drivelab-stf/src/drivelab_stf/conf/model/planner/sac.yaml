# Soft actor-critic (drivelab_stf.sac). STF-SAC's table: gamma 0.98, hidden 256/256, actor lr
# 1e-4, critic lr 3e-4, batch 256, initial log-temperature -3, temperature lr 3e-4, Adam.
# Where the paper is silent: tau 0.005, target entropy -|A| = -2 (SB3, CleanRL).
name: sac
in_dim: ${model.state_width}
goal_dim: 5          # drivelab.schema.GOAL_DIM
ego_dim: 5           # drivelab.schema.EGO_DIM
tokens: 1
action_dim: 2
hidden: ${oc.select:sac_size.hidden,[256,256]}  # rl_scale's sac_size (smoke: 32/32)
gamma: 0.98
tau: 0.005
actor_lr: 1.0e-4
critic_lr: 3.0e-4
alpha_lr: 3.0e-4
init_log_alpha: -3.0
target_entropy: null  # null: -action_dim
batch_size: ${oc.select:sac_size.batch_size,256}
policy_every: 1       # actor and temperature updates per critic update (SB3: 1; CleanRL: 2)
