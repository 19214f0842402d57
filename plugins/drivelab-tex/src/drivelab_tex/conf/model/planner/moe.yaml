# Conventional MoE planner (the "MoE" rows of Table 4; plugin drivelab-tex): linear gate on
# Z~_t, softmax over N, top-K3 experts (renormalised weights), same decoders and head as E-MoE.
# Pair it with the moe_balance loss (Switch Transformer load balance).
name: moe
num_experts: 8         # N
top_k: 2               # K3 active experts per sample
in_dim: ${model.width}
goal_dim: ${data.spec.goal_dim}
ego_dim: ${data.spec.ego_dim}
horizon: ${data.spec.horizon}  # T waypoints (4 at 2 Hz)
dim: null              # d_m; null = in_dim (another value adds a token projection)
film_input: goal       # goal (Eq. 3) | goal+ego
film_hidden: 64        # f_FiLM hidden width
pool: attention        # attention | mean: context tokens -> Z~_t before routing
heads: 4
layers: 1              # decoder layers ("lightweight" TrajDecoder, Eq. 7)
ffn_mult: 2
dropout: 0.0
cross_attend: H        # H (the paper) | H+context: what each decoder cross-attends to
head_hidden: 128       # refining trajectory head
step_scale: 5.0        # metres per decoder output unit
cumulative: true       # decoder outputs per-step displacements, summed
detach_feedback: false # stop gradients through the fed-back waypoints (free running)
