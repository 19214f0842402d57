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
    # when run: evidence: {file: think2drive/steps_contrasts.csv, row: {contrast: <the
    # whole-budget contrast of sweeps/think2drive_steps.yaml>}, scale: small, machines: 1}
    evidence: null
    why: "not run yet: make dreamer-steps SCALE=small (sweeps/think2drive_steps.yaml: 3 seeds x 5k/10k/20k env steps, about 3.5 h on 2 cores); the spread assumed is Tab. 1's per-seed paired std"
    # per seed: the Dreamer's 20k steps ~2 CPU h (both cores, 31 min), SAC's ~0.3 CPU h
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 1.15, sd: 12.0}
  - id: t2d.s44.student_vs_teacher
    claim: the imitation student (TCP on the Dreamer's data) trails its teacher by far
    source: Sec. 4.4
    metric: ds
    paper: {a: 36.4, b: 83.8}
    evidence: null
    why: never run (students against their teacher on the same episodes and seeds)
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 1.0, sd: 12.0}
