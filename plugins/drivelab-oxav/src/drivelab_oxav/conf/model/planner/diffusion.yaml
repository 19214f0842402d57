# DiffusionLTF (plugin drivelab-oxav; Open X-AV Sec. 2.3, Fig. 2, Sec. 3.1): truncated diffusion
# over a trajectory vocabulary, one query per waypoint, DDIM inference, proposal ensembling, and
# an LTF head on the same backbone. Train with the `diffusion` and `trajectory_l1` (ltf) losses.
name: diffusion
in_dim: ${model.width}
goal_dim: ${data.spec.goal_dim}
ego_dim: ${data.spec.ego_dim}
horizon: ${data.spec.horizon}
# the vocabulary (python -m drivelab_oxav.vocab): K anchors from the training split's futures
num_anchors: 20        # K (DiffusionDrive: 20 on NAVSIM)
vocab: ${.dataset}/vocab/${.vocab_method}-k${.num_anchors}.npz
vocab_method: ${oc.select:oxav.vocab_method,fps}   # fps | kmeans (built if missing: make train)
dataset: ${oc.select:oxav.vocab_root,${oc.select:data.root,null}}  # its dataset (train split)
token_grid: null       # the encoder's bev_grid: a position embedding per BEV token
heads: 4
encoder_layers: 2      # trajectory encoder (the paper: 2)
decoder_layers: 6      # decoder (the paper: 6; experiments set fewer at small, oxav.sizes)
mlp_ratio: 2.0
dropout: 0.0
train_timesteps: 1000  # the squared-cosine schedule's length
truncation: 50         # training noises anchors at t ~ U{0..truncation-1} (DiffusionDrive: 50)
inference_start: 20    # DDIM starts from the anchors noised at this t (<= truncation) ...
inference_steps: 2     # ... in this many evenly spaced steps (start must be a multiple)
proposals: 1           # N: the N best-scored denoised anchors are grouped (Sec. 3.1); N <= K
group_radius: 1.0      # m: proposals within this distance at every waypoint share a mode
group_score: prob      # prob (softmax probabilities summed) | logit (raw logits, the paper's words)
ltf_head: true         # the LTF head on the shared backbone (its own L1 loss)
ltf_blend: 0.0         # beta: final = (1 - beta) best group mean + beta LTF (Sec. 3.1: 0.5)
ltf_layers: 2
ltf_scale: 10.0
inference_noise: fixed # fixed (a seeded draw: deterministic closed loop) | random
noise_seed: 0
past_states: 0         # Table 5 row 5: P > 0 adds past positions and past speeds (the P most
                       # recent 2 Hz past states, up to 4) as two status tokens; Tables 2-4: 0
