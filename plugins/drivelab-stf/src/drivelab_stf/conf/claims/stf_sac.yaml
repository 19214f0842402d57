# SAC + STF's claims (trajectory prediction, Table 1; decisions, Tables 2-4) against
# drivelab's tables; read by `make claims` (drivelab.commands.claims documents every key).
# ADE in m (lower is better). Decisions: the paper's success rate per setting, drivelab's
# from the same setting's episodes (success_mean over 3 seeds, unpaired rows).
# cost: the prediction study's 12 jobs took 20 min wall on 2 cores (about 0.056 CPU hours
# a job); an RL job 168 s of training and 10 s of evaluation (median; docs/results-stf.md).
paper: SAC + STF
claims:
  - id: stf.pred.stf_vs_bilstm_highway
    claim: STF predicts with a lower ADE than BiLSTM (highway)
    source: Table 1
    metric: ade_highway
    paper: {a: 0.33, b: 0.74}
    evidence: {file: stf_predictor/prediction_contrasts.csv, row: {contrast: STF − BiLSTM}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.056}
  - id: stf.pred.stf_vs_bilstm_intersection
    claim: STF predicts with a lower ADE than BiLSTM (intersection)
    source: Table 1
    metric: ade_intersection
    paper: {a: 0.42, b: 0.92}
    evidence: {file: stf_predictor/prediction_contrasts.csv, row: {contrast: STF − BiLSTM}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.056}
  - id: stf.pred.stf_vs_transformer_highway
    claim: STF predicts with a lower ADE than Transformer (highway)
    source: Table 1
    metric: ade_highway
    paper: {a: 0.33, b: 1.68}
    evidence: {file: stf_predictor/prediction_contrasts.csv, row: {contrast: STF − Transformer}, scale: small, machines: 1, revisions: 2}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.056}
  - id: stf.pred.stf_vs_transformer_intersection
    claim: STF predicts with a lower ADE than Transformer (intersection)
    source: Table 1
    metric: ade_intersection
    paper: {a: 0.42, b: 2.73}
    evidence: {file: stf_predictor/prediction_contrasts.csv, row: {contrast: STF − Transformer}, scale: small, machines: 1, revisions: 2}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.056}
  - id: stf.pred.stf_vs_egcn_highway
    claim: STF predicts with a lower ADE than EGCN (highway)
    source: Table 1
    metric: ade_highway
    paper: {a: 0.33, b: 0.61}
    evidence: {file: stf_predictor/prediction_contrasts.csv, row: {contrast: STF − EGCN}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.056}
  - id: stf.pred.stf_vs_egcn_intersection
    claim: STF predicts with a lower ADE than EGCN (intersection)
    source: Table 1
    metric: ade_intersection
    paper: {a: 0.42, b: 0.63}
    evidence: {file: stf_predictor/prediction_contrasts.csv, row: {contrast: STF − EGCN}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.056}
  - id: stf.sac.highway_vs_bi
    claim: STF-SAC succeeds more often than Bi-SAC (highway)
    source: Tables 2-4
    metric: success
    paper: {a: 100, b: 69}
    evidence: {file: stf_sac/highway.csv, kind: unpaired, a: {model: STF-SAC (ours)}, b: {model: Bi-SAC}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.05}
  - id: stf.sac.intersection_vs_egcn
    claim: STF-SAC succeeds more often than EGCN-SAC (intersection)
    source: Tables 2-4
    metric: success
    paper: {a: 100, b: 60}
    evidence: {file: stf_sac/intersection.csv, kind: unpaired, a: {model: STF-SAC (ours)}, b: {model: EGCN-SAC}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.05}
  - id: stf.sac.intersection_vs_bi
    claim: STF-SAC succeeds more often than Bi-SAC (intersection)
    source: Tables 2-4
    metric: success
    paper: {a: 100, b: 30}
    evidence: {file: stf_sac/intersection.csv, kind: unpaired, a: {model: STF-SAC (ours)}, b: {model: Bi-SAC}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.05}
  - id: stf.sac.obstacles_abcd_vs_egcn
    claim: STF-SAC succeeds more often than EGCN-SAC (obstacles A, B, C, D)
    source: Tables 2-4
    metric: success
    paper: {a: 76, b: 65}
    evidence: {file: stf_sac/obstacles_abcd.csv, kind: unpaired, a: {model: STF-SAC (ours)}, b: {model: EGCN-SAC}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.05}
  - id: stf.sac.obstacles_abcd_vs_bi
    claim: STF-SAC succeeds more often than Bi-SAC (obstacles A, B, C, D)
    source: Tables 2-4
    metric: success
    paper: {a: 76, b: 54}
    evidence: {file: stf_sac/obstacles_abcd.csv, kind: unpaired, a: {model: STF-SAC (ours)}, b: {model: Bi-SAC}, scale: small, machines: 1}
    cost: {jobs_per_seed: 2, cpu_hours_per_job: 0.05}
