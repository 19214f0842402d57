# E-MoE, the experience-driven MoE planner (TEX-Drive Sec. 3.3; plugin drivelab-tex): routing
# against expert memories M (Eq. 4), top-K3 experts, momentum memory update of the top-1
# expert (Eq. 5), gated fusion (Eq. 6), per-expert autoregressive decoding (Eq. 7).
name: emoe
num_experts: 8         # N
top_k: 2               # K3 active experts per sample
momentum: 0.05         # mu of Eq. 5
memory_update: train   # train | always (also in eval/closed loop: episode-order dependent) | never
memory_init: orthogonal  # orthogonal (rows of norm sqrt(d_m)) | normal
proj: identity         # f_proj of Eq. 5, fixed: identity | random (orthogonal)
temperature: 1.0       # tau: R_t = softmax(s_t / tau); 1.0 = Eq. 4 as written (the paper has none)
restart: 0             # re-seed a memory nobody chose top-1 for this many updates (0: off, the paper)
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
