# TEX-Drive's claims (TEX-Drive, Sec. 4.3, Tables 3-4) against drivelab's tables; read by
# `make claims` (drivelab.commands.claims documents every key). paper a / b: the paper's
# numbers of the two sides; evidence: the committed table row holding drivelab's a - b
# (file under docs/results/; a table row's ds_diff is reference - row, hence sign).
# cost: one more training seed of a contrast trains and evaluates both rows
# (cpu_hours_per_job: a job's train + eval wall time at small, one core each: the 3-seed
# study's 61 min 50 s for 21 jobs on 2 cores, docs/results.md §3). Every row reads
# tex_table4/: the 5-seed rerun (the code of 2026-12-24, seeds 0-4 of five rows), extended
# on 2026-12-25 (code of 43f64d7) by no history + MoE / E-MoE at seeds 0-4 and more seeds of
# the other rows (`--with-records`, docs/results.md §3.1). The 3-seed study before it
# (tex_table4_3seeds/, another code revision) is not pooled with it.
paper: TEX-Drive
claims:
  - id: tex.t4.tp_vs_none
    claim: TP history beats no history (single decoder)
    source: Table 4
    metric: ds
    paper: {a: 57.86, b: 53.77}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "TP − no history (single decoder)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/tp_single}, b: {experiment: tex_table4/none_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.ktp_vs_none
    claim: KTP beats no history (single decoder)
    source: Table 4
    metric: ds
    paper: {a: 62.74, b: 53.77}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "KTP − no history (single decoder)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/ktp_single}, b: {experiment: tex_table4/none_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.ktp_vs_tp
    claim: KTP beats TP (single decoder)
    source: Table 4
    metric: ds
    paper: {a: 62.74, b: 57.86}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "KTP − TP (single decoder)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/ktp_single}, b: {experiment: tex_table4/tp_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.moe_vs_single
    claim: a MoE planner beats a single decoder (no history)
    source: Table 4
    metric: ds
    paper: {a: 55.15, b: 53.77}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "MoE − single (no history)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/none_moe}, b: {experiment: tex_table4/none_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.emoe_vs_single
    claim: E-MoE beats a single decoder (no history)
    source: Table 4
    metric: ds
    paper: {a: 61.72, b: 53.77}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "E-MoE − single (no history)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/none_emoe}, b: {experiment: tex_table4/none_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.emoe_vs_moe
    claim: E-MoE beats a conventional MoE (no history)
    source: Table 4
    metric: ds
    paper: {a: 61.72, b: 55.15}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "E-MoE − MoE (no history)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/none_emoe}, b: {experiment: tex_table4/none_moe}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.moe_vs_single_tp
    claim: a MoE planner beats a single decoder (TP history)
    source: Table 4
    metric: ds
    paper: {a: 58.27, b: 57.86}
    evidence: {file: tex_table4/table_contrasts.csv, row: {contrast: "MoE − single (TP)"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/tp_moe}, b: {experiment: tex_table4/tp_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.emoe_on_ktp
    claim: E-MoE beats a single decoder on KTP (the full model against KTP + single)
    source: Table 4
    metric: ds
    paper: {a: 68.22, b: 62.74}
    evidence: {file: tex_table4/table.csv, row: {ktp: "✓", emoe: "✗"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/ktp_emoe}, b: {experiment: tex_table4/ktp_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.full_vs_tp_moe
    claim: KTP + E-MoE beats TP + MoE (Sec. 4.3's headline ablation)
    source: Table 4
    metric: ds
    paper: {a: 68.22, b: 58.27}
    evidence: {file: tex_table4/table.csv, row: {ktp: TP, emoe: MoE}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/ktp_emoe}, b: {experiment: tex_table4/tp_moe}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.full_vs_none
    claim: KTP + E-MoE beats no history + single decoder
    source: Table 4
    metric: ds
    paper: {a: 68.22, b: 53.77}
    evidence: {file: tex_table4/table.csv, row: {ktp: "✗", emoe: "✗"}, scale: small, machines: 1, revisions: 2, record: tex_table4/table.csv, jobs: {a: {experiment: tex_table4/ktp_emoe}, b: {experiment: tex_table4/none_single}}}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t4.full_vs_tp_moe_ma
    claim: KTP + E-MoE has a higher Multi-Ability score than TP + MoE
    source: Table 4
    metric: ma
    paper: {a: 45.09, b: 33.59}
    evidence: {file: tex_table4/table.csv, kind: unpaired, a: {ktp: "✓", emoe: "✓"}, b: {ktp: TP, emoe: MoE}, scale: small, machines: 1, revisions: 2}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t3.routing_entropy
    claim: KTP + E-MoE routes with lower entropy than TP + MoE
    source: Table 3
    metric: routing_entropy
    paper: {a: 0.49, b: 0.78}
    evidence: {file: tex_table3/table.csv, kind: unpaired, a: {method: KTP + E-MoE}, b: {method: TP + MoE}, scale: small, machines: 1, revisions: 2}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t3.persistence
    claim: KTP + E-MoE keeps its expert longer (temporal persistence) than TP + MoE
    source: Table 3
    metric: temporal_persistence
    paper: {a: 4.8, b: 1.9}
    evidence: {file: tex_table3/table.csv, kind: unpaired, a: {method: KTP + E-MoE}, b: {method: TP + MoE}, scale: small, machines: 1, revisions: 2}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
  - id: tex.t3.utilization_entropy
    claim: KTP + E-MoE uses its experts less uniformly (utilisation entropy) than TP + MoE
    source: Table 3
    metric: utilization_entropy
    paper: {a: 0.61, b: 0.83}
    evidence: {file: tex_table3/table.csv, kind: unpaired, a: {method: KTP + E-MoE}, b: {method: TP + MoE}, scale: small, machines: 1, revisions: 2}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.032}
