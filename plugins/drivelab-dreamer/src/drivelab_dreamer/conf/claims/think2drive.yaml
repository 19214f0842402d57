# Think2Drive's claims (Tab. 1, Sec. 4.4) against drivelab's tables; read by `make claims`
# (drivelab.commands.claims documents every key). cost: a job trains 30 min of wall clock
# on both cores (2 env workers), 1 CPU hour.
paper: Think2Drive
claims:
  - id: t2d.t1.dreamer_vs_model_free_wall
    claim: the model-based Dreamer beats model-free RL (the paper's Roach, PPO; SAC here) at the same training budget (wall clock here)
    source: Tab. 1
    metric: ds
    paper: {a: 83.8, b: 57.5}
    evidence: {file: think2drive/table1.csv, row: {model: "model-free SAC (the paper's Roach row: PPO)"}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 1.0}
  - id: t2d.t1.dreamer_vs_model_free_steps
    claim: the model-based Dreamer beats model-free RL at the same number of environment steps
    source: Tab. 1, Sec. 4.3 (sample efficiency)
    metric: ds
    paper: {a: 83.8, b: 57.5}
    evidence: null
    why: never run at equal env steps; the spread assumed is Tab. 1's per-seed paired std (the study of docs/results/think2drive/table1.csv)
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 1.0, sd: 12.0}
  - id: t2d.s44.student_vs_teacher
    claim: the imitation student (TCP on the Dreamer's data) trails its teacher by far
    source: Sec. 4.4
    metric: ds
    paper: {a: 36.4, b: 83.8}
    evidence: null
    why: never run (students against their teacher on the same episodes and seeds)
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 1.0, sd: 12.0}
