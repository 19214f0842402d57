# RNN baseline (plugin drivelab-tex): a GRU over the history frames' pooled features
# (padding frames skipped), its final state fused into the current tokens.
name: rnn
dim: ${model.width}
hidden: ${model.width}
layers: 1
mlp_ratio: 2.0
