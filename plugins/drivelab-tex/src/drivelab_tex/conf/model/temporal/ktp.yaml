# KTP, key-frame guided temporal perception (TEX-Drive Sec. 3.2, Eq. 1-2; plugin drivelab-tex):
# s_i = s_q^i + s_r^i + lambda * exp(-(K1 - i)), top-K2 frames, recency-weighted fusion.
name: ktp
dim: ${model.width}
history: ${data.spec.history}  # K1 (paper: 20), must equal the data's history frames
k2: 3                          # K2 key frames kept (paper Fig. 3 sweeps it)
lam: 1.0                       # lambda: temporal-bias weight (Eq. 1) and decay of w_i (Eq. 2)
heads: 4                       # fusion attention heads
score_grad: straight_through   # straight_through | residual | none (Eq. 2 verbatim: no score grad)
score_dim: null                # d of W_q, W_k (null: dim)
quality: sigmoid               # s_q head output: sigmoid | tanh | linear
quality_hidden: null           # null: dim
fusion_layers: 1
mlp_ratio: 2.0
