# TP (TEX-Drive Table 4, plugin drivelab-tex): all K1 history frames, unfiltered; the current
# tokens cross-attend to every real history token (+ a learned per-frame-age embedding).
name: tp
dim: ${model.width}
history: ${data.spec.history}  # K1, must equal the data's history frames
heads: 4
layers: 1
mlp_ratio: 2.0
