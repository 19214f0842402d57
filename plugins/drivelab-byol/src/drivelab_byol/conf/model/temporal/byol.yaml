# BYOL-Drive's state predictor (plugin drivelab-byol; Sec. 4.1.2, Algorithm 1): recurrent
# P_φ (GRU) h_{t+1} = P(s_t, h_t), action-conditioned U_φ(h_{t+1}, a_t) -> (μ̂, σ̂)_{t+1},
# and the EMA target encoder E_ξ. Trains on chunk batches; the agent keeps h_t per episode.
name: byol
in_dim: 8             # the encoder's out_dim: 2 x state_channels (μ and σ per cell)
grid: ${model.encoder.grid}
hidden: 256            # D_h
embed: 256             # the GRU's input embedding of s_t
action_dim: 2          # a_t: ContinuousAction [acc, steer], the mean between two frames
predict: true          # false: no U_φ and no target branch (the rows without L_pred)
predictor_hidden: 256
tau: 0.99              # τ_base of ξ <- τ ξ + (1 - τ) θ (paper: 0.996 for long runs)
tau_schedule: cosine   # cosine: BYOL's ramp from tau to 1 over training | constant
sample: train          # s_t = μ + σ ε in training, μ in evaluation | always | never
min_std: 1.0e-3
loss_frames: windows   # L_pred, L_BeV at the windows' frames (Algorithm 1's samples) | all
