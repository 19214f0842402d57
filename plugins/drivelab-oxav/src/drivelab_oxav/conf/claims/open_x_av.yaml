# Open X-AV's claims (Tables 2-5) against drivelab's tables; read by `make claims`
# (drivelab.commands.claims documents every key). TR (drivelab's trust-region score) stands
# for the paper's RFS; FDE is over 2 s here, 5 s there, so only signs compare.
# cost (CPU hours per job, one core each): Table 2's 6 training jobs took 93 min wall on 2
# cores (docs/results-oxav.md), about 0.52 h a job; a post-training of Tables 3-4 about
# 0.035 h (49.5 CPU min for Table 4's 24); a past-states job about 0.43 h (26 min alone).
paper: Open X-AV
claims:
  - id: oxav.t2.diffusion_vs_ltf_tr
    claim: the diffusion decoder alone does not improve LTF's score (TR)
    source: Table 2, Sec. 3.1
    metric: tr
    paper: {a: 7.88, b: 7.91}
    evidence: {file: oxav_table2/table.csv, kind: unpaired, a: {method: DiffusionLTF}, b: {method: LTF}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.52}
  - id: oxav.t2.ensemble_vs_diffusion_tr
    claim: proposal ensembling (N=10) raises DiffusionLTF's score (TR)
    source: Table 2
    metric: tr
    paper: {a: 7.97, b: 7.88}
    evidence: {file: oxav_table2/table.csv, kind: unpaired, a: {method: ensembling N=10}, b: {method: DiffusionLTF}, scale: small, machines: 1}
    cost: {jobs_per_seed: 1, cpu_hours_per_job: 0.52}
  - id: oxav.t2.ensemble_vs_ltf_tr
    claim: DiffusionLTF with ensembling (N=10) beats LTF (TR)
    source: Table 2
    metric: tr
    paper: {a: 7.97, b: 7.91}
    evidence: {file: oxav_table2/table.csv, kind: unpaired, a: {method: ensembling N=10}, b: {method: LTF}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.52}
  - id: oxav.t2.ensemble_vs_ltf_fde
    claim: DiffusionLTF with ensembling (N=10) has a lower FDE than LTF
    source: Table 2
    metric: fde
    paper: {a: 5.63, b: 5.77}
    evidence: {file: oxav_table2/table.csv, kind: unpaired, a: {method: ensembling N=10}, b: {method: LTF}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.52}
  - id: oxav.t2.n5_vs_n1_tr
    claim: more proposals (N=5 against N=1) raise the score a little (TR)
    source: Table 2
    metric: tr
    paper: {a: 7.97, b: 7.95}
    evidence: {file: oxav_table2/table.csv, kind: unpaired, a: {method: ensembling N=5}, b: {method: ensembling N=1}, scale: small, machines: 1}
    cost: {jobs_per_seed: 1, cpu_hours_per_job: 0.52}
  - id: oxav.t3.all_vs_target_fde
    claim: pre-training on every auxiliary source lowers FDE against target-only
    source: Table 3
    metric: fde
    paper: {a: 5.73, b: 6.33}
    evidence: {file: oxav_table3/table.csv, kind: unpaired, a: {synth: "✓", plan: "✓", percep: "✓"}, b: {synth: "✗", plan: "✗", percep: "✗"}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.035}
  - id: oxav.t3.all_vs_target_tr
    claim: pre-training on every auxiliary source raises the score (TR) against target-only
    source: Table 3
    metric: tr
    paper: {a: 7.84, b: 7.52}
    evidence: {file: oxav_table3/table.csv, kind: unpaired, a: {synth: "✓", plan: "✓", percep: "✓"}, b: {synth: "✗", plan: "✗", percep: "✗"}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.035}
  - id: oxav.t3.percep_vs_target_tr
    claim: pre-training on the perception source (WOD-P) alone raises the score (TR) against target-only
    source: Table 3
    metric: tr
    paper: {a: 7.85, b: 7.52}
    evidence: {file: oxav_table3/table.csv, kind: unpaired, a: {synth: "✗", plan: "✗", percep: "✓"}, b: {synth: "✗", plan: "✗", percep: "✗"}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.035}
  - id: oxav.t4.synth_post_fde
    claim: continuing the synthetic source (CARLA) in post-training raises FDE
    source: Table 4
    metric: fde
    paper: {a: 6.25, b: 5.73}
    evidence: {file: oxav_table4/table_contrasts.csv, row: {contrast: synth − none}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.035}
  - id: oxav.t5.past_states
    claim: past speeds and positions as status tokens improve DiffusionLTF (test RFS, submissions 5 against 4)
    source: Table 5, row 5
    metric: tr
    paper: {a: 7.59, b: 7.49}
    evidence: null
    why: never run (make oxav-past-states); the spread assumed is Table 2's DiffusionLTF TR std over seeds
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.43, sd: 0.25}
