# BYOL-Drive's claims (Table 4) against drivelab's tables; read by `make claims`
# (drivelab.commands.claims documents every key). cost: the study's 12 jobs took 70 min wall
# on 2 cores (docs/results-byol.md), about 0.19 CPU hours a job.
paper: BYOL-Drive
claims:
  - id: byol.t4.bev_vs_base
    claim: BEV supervision (+BeV) beats the policy loss alone (Base)
    source: Table 4
    metric: ds
    paper: {a: 55.6, b: 39.1}
    evidence: {file: byol_table4/table_contrasts.csv, row: {contrast: +BeV − Base}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.19}
  - id: byol.t4.byol_vs_base
    claim: the BYOL world-model loss (+BYOL) beats Base
    source: Table 4
    metric: ds
    paper: {a: 41.6, b: 39.1}
    evidence: {file: byol_table4/table_contrasts.csv, row: {contrast: +BYOL − Base}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.19}
  - id: byol.t4.full_vs_bev
    claim: BYOL adds to BEV supervision (Full against +BeV)
    source: Table 4
    metric: ds
    paper: {a: 68.6, b: 55.6}
    evidence: {file: byol_table4/table_contrasts.csv, row: {contrast: Full − +BeV (BYOL beyond BEV supervision)}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.19}
  - id: byol.t4.full_vs_byol
    claim: BEV supervision adds to BYOL (Full against +BYOL)
    source: Table 4
    metric: ds
    paper: {a: 68.6, b: 41.6}
    evidence: {file: byol_table4/table_contrasts.csv, row: {contrast: Full − +BYOL}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.19}
  - id: byol.t4.full_vs_base
    claim: both auxiliary losses together (Full) beat Base
    source: Table 4
    metric: ds
    paper: {a: 68.6, b: 39.1}
    evidence: {file: byol_table4/table.csv, row: {bev: "✗", byol: "✗"}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.19}
